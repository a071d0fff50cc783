"""Where a generated report's figures come from: the date (UTC), the code (its commit, or
the package's version outside a git checkout), the machine and the exact command."""

from __future__ import annotations

import os
import platform
import shlex
import subprocess
from datetime import datetime, timezone
from pathlib import Path


def _git(*argv: str, cwd: Path) -> str | None:
    """``git argv`` in ``cwd``: its stdout stripped, or None (no git, not a checkout)."""
    try:
        r = subprocess.run(["git", *argv], cwd=cwd, capture_output=True, text=True, timeout=20)
    except (OSError, subprocess.SubprocessError):
        return None
    return r.stdout.strip() if r.returncode == 0 else None


def code_version() -> str:
    """The package's commit, ``git rev-parse --short HEAD`` with "-dirty" if tracked files
    have changes, when the package runs from a git checkout that tracks it; else
    ``ibs-force <version>``."""
    import ibs_force

    pkg = Path(ibs_force.__file__).resolve().parent
    version = f"ibs-force {ibs_force.__version__}"
    if _git("ls-files", "--error-unmatch", "__init__.py", cwd=pkg) is None:  # not this package's checkout
        return version
    head = _git("rev-parse", "--short", "HEAD", cwd=pkg)
    if not head:
        return version
    changes = _git("status", "--porcelain", "--untracked-files=no", cwd=pkg)
    return f"{head}{'-dirty' if changes else ''} ({version})"


def cpu_model() -> str | None:
    """The CPU's model name from /proc/cpuinfo (Linux), else ``platform.processor()`` or None."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as fh:
            for line in fh:
                key, _, value = line.partition(":")
                if key.strip() in ("model name", "Hardware", "Model") and value.strip():
                    return value.strip()
    except OSError:
        pass
    return platform.processor() or None


def provenance(argv: list[str]) -> dict:
    """The stamp of a report made by ``ibs-force argv``: date_utc, code, platform, python,
    cpu, cores, command."""
    return {
        "date_utc": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "code": code_version(),
        "platform": platform.platform(),
        "python": f"{platform.python_implementation()} {platform.python_version()}",
        "cpu": cpu_model() or "unknown",
        "cores": os.cpu_count() or 1,
        "command": "ibs-force " + shlex.join(argv),
    }


def stamp_markdown(prov: dict) -> str:
    """The stamp as a Markdown list."""
    return "\n".join(
        [
            f"- Generated: {prov['date_utc']}",
            f"- Code: {prov['code']}",
            f"- Machine: {prov['platform']}; {prov['cpu']}; {prov['cores']} cores",
            f"- Python: {prov['python']}",
            f"- Command: `{prov['command']}`",
        ]
    )
