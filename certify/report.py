"""The report folder: certificate.json, appendix.md/.tex, junit.xml and figures, written atomically.

The appendix is rendered from the certificate dictionary and the list of figure files
alone (``certify.appendix.render_appendix``), so ``regenerate_appendix(folder)`` rebuilds it
from a committed report without the model.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

from certify import figures  # a module reference: tests stub figures.make_figures
from certify.appendix import render_appendix
from certify.bib import BIB_NAME, bib_text, tex_bibliography
from certify.certificate import SCHEMA_TAG, CertificateError, certificate_dict, dumps_certificate, validate_certificate
from certify.junit import junit_xml
from certify.render import FIGURE_DIR, cited_keys
from pcbf_verify.checkpoint import atomic_write_text, nearest_writable_folder
from pcbf_verify.errors import InputError

REPORT_FILES = ("certificate.json", "appendix.md", "appendix.tex", "appendix_standalone.tex", BIB_NAME, "junit.xml",
                "figures")

# ----------------------------------------------------------------------------- the folder


def is_report_folder(path: Path) -> bool:
    """Return whether ``path`` is a folder this module wrote (or an empty one), which may be replaced."""
    path = Path(path)
    if not path.is_dir():
        return False
    entries = list(path.iterdir())
    if not entries:
        return True
    try:
        tag = json.loads((path / "certificate.json").read_text(encoding="utf-8")).get("schema")
    except (OSError, ValueError, AttributeError):
        return False
    if tag != SCHEMA_TAG:
        return False
    # Compiling the appendix in place leaves LaTeX's own files beside ours: those are fine to replace too.
    return all(e.name in REPORT_FILES or e.name.startswith("appendix_standalone.") for e in entries)


def check_out_dir(path: Path) -> Path:
    """Return ``path`` if a report may be written there, else raise InputError (a file, or a foreign folder)."""
    path = Path(path)
    if path.exists() or path.is_symlink():
        if not path.is_dir() or path.is_symlink():
            raise InputError(f"{path}: exists and is not a report folder; choose another --out")
        if not is_report_folder(path):
            raise InputError(f"{path}: is a folder that is not a pcbf-verify report; refusing to overwrite it")
    nearest_writable_folder(path, "the report folder")
    return path


def _replace_folder(new: Path, target: Path) -> None:
    """Move the finished folder ``new`` to ``target``, replacing an old report there; never half-written."""
    if not target.exists():
        os.rename(new, target)
        return
    old = Path(tempfile.mkdtemp(prefix=f".{target.name}.old-", dir=target.parent))
    os.rmdir(old)
    os.rename(target, old)
    try:
        os.rename(new, target)
    except BaseException:
        os.rename(old, target)
        raise
    shutil.rmtree(old, ignore_errors=True)


def _artifacts_of(certification: Any) -> dict[str, dict]:
    """Return {check name: artifacts} from a Certification's checks (a plain dict has none)."""
    found: dict[str, dict] = {}
    for check in getattr(certification, "checks", None) or []:
        artifacts = getattr(check, "artifacts", None)
        if isinstance(artifacts, dict) and artifacts:
            found[getattr(check, "name", "")] = artifacts
    return found


def report_certificate(certification: Any, invocation: dict | None = None) -> dict:
    """Return the certificate dictionary of a run, with the command line that made it (``invocation``) if given."""
    cert = certificate_dict(certification)
    if invocation is not None:
        cert["invocation"] = {"argv": [str(a) for a in invocation.get("argv", [])]}
    return cert


def write_report(certification: Any, out_dir, barrier=None, history: dict | None = None,
                 invocation: dict | None = None) -> Path:
    """Write the report folder for a certification atomically and return its path.

    ``certification`` is a Certification (its checks' artifacts feed the figures) or a
    certificate dict.  ``barrier`` draws the set and margin figures, ``history`` the training curves,
    ``invocation`` (``{"argv": [...]}``) is the command line recorded for the reproducibility section.
    """
    cert = report_certificate(certification, invocation)
    validate_certificate(cert)
    text = dumps_certificate(cert)
    barrier = barrier if barrier is not None else getattr(certification, "barrier", None)
    out = check_out_dir(Path(out_dir))
    out.absolute().parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.absolute().parent))
    try:
        (tmp / "certificate.json").write_text(text, encoding="utf-8")
        (tmp / "junit.xml").write_bytes(junit_xml(cert))
        stems = figures.make_figures(cert, tmp / FIGURE_DIR, _artifacts_of(certification), barrier, history,
                               closed_loop_plot=getattr(certification, "closed_loop_plot", None))
        _write_appendix(tmp, cert, stems)
        _replace_folder(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


STANDALONE_HEAD = r"""% Compiles the appendix on its own: pdflatex appendix_standalone.tex, twice (in the report folder).
% No BibTeX run is needed: the cited entries of references.bib follow as a thebibliography list.
\documentclass[10pt]{article}
\usepackage[T1]{fontenc}
\usepackage{lmodern}
\usepackage[a4paper,margin=2cm]{geometry}
\usepackage{booktabs}
\usepackage{graphicx}
\usepackage[font=small]{caption}
\setlength{\textfloatsep}{10pt plus 2pt minus 2pt}
\renewcommand{\topfraction}{0.85}
\renewcommand{\textfraction}{0.1}
\renewcommand{\floatpagefraction}{0.75}
\begin{document}
\input{appendix}
"""


def standalone_tex(cited: list[str]) -> str:
    """The standalone wrapper: the fragment and, BibTeX-free, the references it cites."""
    return STANDALONE_HEAD + ("{\\small\n" + tex_bibliography(cited) + "}\n" if cited else "") + "\\end{document}\n"


def _write_appendix(folder: Path, cert: dict, stems: list[str]) -> tuple[Path, Path]:
    md, tex = render_appendix(cert, stems)
    paths = (folder / "appendix.md", folder / "appendix.tex", folder / "appendix_standalone.tex", folder / BIB_NAME)
    for path, content in zip(paths, (md, tex, standalone_tex(cited_keys(tex)), bib_text())):
        atomic_write_text(path, content)
    return paths[0], paths[1]


def figure_names_in(folder: Path) -> list[str]:
    """Return the figure stems present in a report folder as both PNG and PDF, in the usual order."""
    fig_dir = Path(folder) / FIGURE_DIR
    stems = {p.stem for p in fig_dir.glob("*.pdf") if (fig_dir / f"{p.stem}.png").is_file()} if fig_dir.is_dir() else set()
    return [s for s in figures.FIGURE_ORDER if s in stems] + sorted(stems - set(figures.FIGURE_ORDER))


def regenerate_appendix(folder) -> tuple[Path, Path]:
    """Rebuild appendix.md/.tex of a report folder from its certificate.json and figures; return their paths."""
    folder = Path(folder)
    try:
        cert = json.loads((folder / "certificate.json").read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise InputError(f"{folder}: no readable certificate.json ({exc})") from None
    try:
        validate_certificate(cert)
    except CertificateError as exc:
        raise InputError(f"{folder}/certificate.json: {exc}") from None
    return _write_appendix(folder, cert, figure_names_in(folder))
