"""JUnit XML for CI dashboards: one test case per check of a certificate.

JUnit has no formal specification; this writes the subset every CI reader accepts:
``<testsuites><testsuite name tests failures errors skipped time><testcase classname name time>``
with ``<failure>``, ``<error>`` or ``<skipped>`` children carrying the check's summary.
"""

from __future__ import annotations

import json
import re
import xml.etree.ElementTree as ET

# Characters XML 1.0 cannot hold at all; a summary with a stray control byte must not break the file.
_INVALID_XML = re.compile("[\x00-\x08\x0b\x0c\x0e-\x1f\ufffe\uffff]")


def _clean(text) -> str:
    """Return ``text`` as a string XML 1.0 can store."""
    return _INVALID_XML.sub("?", str(text))


def _seconds(value) -> str:
    try:
        return f"{max(float(value), 0.0):.3f}"
    except (TypeError, ValueError):
        return "0.000"


def case_status(check: dict, cert: dict) -> str:
    """Return how a check is reported: its status, except the emptiness check behind a vacuous verdict.

    A vacuous verdict fails the gate (exit 5), so its emptiness case is a failure, also when the
    check itself only says "no point of C found" (inconclusive); with --allow-vacuous (exit 0) it is
    reported as skipped, with the reason.
    """
    status = check.get("status")
    if cert.get("verdict") == "vacuous" and (check.get("name") == "emptiness" or (
            check.get("name") == "required" and status != "passed")):
        return "allowed" if cert.get("exit_code") == 0 else "failed"
    return status


def junit_element(cert: dict) -> ET.Element:
    """Return the ``<testsuites>`` element for a certificate dictionary."""
    system = cert.get("system", {})
    checks = cert.get("checks", [])
    suite_name = f"pcbf-certify {system.get('ref', '?')}"
    classname = f"pcbf_certify.{system.get('name', 'system')}"
    statuses = [case_status(c, cert) for c in checks]
    failures = sum(s == "failed" for s in statuses)
    errors = sum(s == "error" for s in statuses)
    skipped = sum(s in ("skipped", "inconclusive", "allowed") for s in statuses)
    total_time = _seconds(cert.get("timings", {}).get("total", sum(float(c.get("seconds", 0.0)) for c in checks)))
    counts = {"tests": str(len(checks)), "failures": str(failures), "errors": str(errors), "skipped": str(skipped)}

    root = ET.Element("testsuites", {"name": "pcbf-certify", **counts, "time": total_time})
    suite = ET.SubElement(root, "testsuite", {"name": _clean(suite_name), **counts, "time": total_time,
                                              "timestamp": _clean(cert.get("created", ""))})
    props = ET.SubElement(suite, "properties")
    level = cert.get("level")
    for key, value in (
        ("verdict", cert.get("verdict")),
        ("level", "none" if level is None else level),
        ("exit_code", cert.get("exit_code")),
        ("margin", cert.get("claim", {}).get("margin")),
        ("model_sha256", cert.get("model", {}).get("sha256")),
        ("system_fingerprint", system.get("fingerprint")),
    ):
        ET.SubElement(props, "property", {"name": key, "value": _clean("" if value is None else value)})

    for check, status in zip(checks, statuses):
        case = ET.SubElement(suite, "testcase", {"classname": _clean(classname), "name": _clean(check.get("name", "?")),
                                                 "time": _seconds(check.get("seconds", 0.0))})
        summary = _clean(check.get("summary", ""))
        if status == "allowed":
            ET.SubElement(case, "skipped", {"message": _clean(f"vacuous, allowed by --allow-vacuous: {summary}")})
        elif status == "failed":
            child = ET.SubElement(case, "failure", {"message": summary, "type": "failed"})
            cex = check.get("counterexamples", [])
            if check.get("name") == "emptiness":
                child.text = _clean(f"{summary}\nverdict {cert.get('verdict')}: the claim protects no state of "
                                    "substance (C empty, not shown non-empty, or below --min-volume)")
            else:
                child.text = _clean(f"{summary}\n{len(cex)} counterexample(s); first: {json.dumps(cex[:1])}")
        elif status == "error":
            ET.SubElement(case, "error", {"message": summary, "type": "error"}).text = summary
        elif status in ("skipped", "inconclusive"):
            # JUnit knows no "inconclusive": it is not a pass, so it is reported as skipped with the reason.
            ET.SubElement(case, "skipped", {"message": _clean(f"{status}: {summary}")})
        out = ET.SubElement(case, "system-out")
        out.text = _clean(f"{check.get('status')}: {summary}\nfigures: {json.dumps(check.get('figures', {}), sort_keys=True)}")
    return root


def junit_xml(cert: dict) -> bytes:
    """Return the JUnit XML document (UTF-8 bytes, with declaration) for a certificate dictionary."""
    root = junit_element(cert)
    ET.indent(root)
    return ET.tostring(root, encoding="utf-8", xml_declaration=True)
