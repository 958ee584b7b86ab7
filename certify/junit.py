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


def junit_element(cert: dict) -> ET.Element:
    """Return the ``<testsuites>`` element for a certificate dictionary."""
    system = cert.get("system", {})
    checks = cert.get("checks", [])
    suite_name = f"pcbf-certify {system.get('ref', '?')}"
    classname = f"pcbf_certify.{system.get('name', 'system')}"
    failures = sum(c.get("status") == "failed" for c in checks)
    errors = sum(c.get("status") == "error" for c in checks)
    skipped = sum(c.get("status") in ("skipped", "inconclusive") for c in checks)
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

    for check in checks:
        case = ET.SubElement(suite, "testcase", {"classname": _clean(classname), "name": _clean(check.get("name", "?")),
                                                 "time": _seconds(check.get("seconds", 0.0))})
        status = check.get("status")
        summary = _clean(check.get("summary", ""))
        if status == "failed":
            child = ET.SubElement(case, "failure", {"message": summary, "type": "failed"})
            cex = check.get("counterexamples", [])
            child.text = _clean(f"{summary}\n{len(cex)} counterexample(s); first: {json.dumps(cex[:1])}")
        elif status == "error":
            ET.SubElement(case, "error", {"message": summary, "type": "error"}).text = summary
        elif status in ("skipped", "inconclusive"):
            # JUnit knows no "inconclusive": it is not a pass, so it is reported as skipped with the reason.
            ET.SubElement(case, "skipped", {"message": _clean(f"{status}: {summary}")})
        out = ET.SubElement(case, "system-out")
        out.text = _clean(f"{status}: {summary}\nfigures: {json.dumps(check.get('figures', {}), sort_keys=True)}")
    return root


def junit_xml(cert: dict) -> bytes:
    """Return the JUnit XML document (UTF-8 bytes, with declaration) for a certificate dictionary."""
    root = junit_element(cert)
    ET.indent(root)
    return ET.tostring(root, encoding="utf-8", xml_declaration=True)
