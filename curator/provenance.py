"""Provenance: the commit, CPU and date that model cards, manifests and reports carry, so a
figure can be traced to the code and the machine that made it. Ground floor: imports nothing of
curator."""

from __future__ import annotations

import datetime
import platform
import subprocess
from collections.abc import Iterable
from pathlib import Path


def code_commit(mark_dirty: bool = False) -> str:
    """The checkout's short commit ('unknown' outside git); with ``mark_dirty``, ``-dirty`` when
    curator/ has uncommitted changes (a model or figure made from them is not that commit's)."""
    package = Path(__file__).resolve().parents[0]

    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", str(package.parent), *args], capture_output=True, text=True, timeout=10).stdout.strip()

    try:
        commit = git("rev-parse", "--short", "HEAD") or "unknown"
        dirty = mark_dirty and commit != "unknown" and bool(git("status", "--porcelain", "--", str(package)))
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return commit + ("-dirty" if dirty else "")


def cpu_model() -> str:
    """The CPU's model name, with its family/model numbers and vector units where /proc/cpuinfo
    has them: virtual machines often report a bare "AMD EPYC", and two such CPUs (family 25 and
    family 26, AVX2 and AVX-512) trained the built-in detector 2x apart."""
    try:
        info = _cpuinfo_first_block(Path("/proc/cpuinfo").read_text())
    except OSError:
        info = {}
    name = info.get("model name") or platform.processor() or platform.machine()
    flags = set(info.get("flags", "").split())
    details = []
    if "cpu family" in info and "model" in info:
        details.append(f"family {info['cpu family']} model {info['model']}")
    if flags:
        details.append("AVX-512" if "avx512f" in flags else "AVX2" if "avx2" in flags else "no AVX2")
        details.append("AMX" if "amx_tile" in flags else "no AMX")
    return f"{name} ({', '.join(details)})" if details else name


def _cpuinfo_first_block(text: str) -> dict[str, str]:
    """``key: value`` pairs of the first processor in /proc/cpuinfo's text."""
    info: dict[str, str] = {}
    for line in text.splitlines():
        if not line.strip():
            if info:
                break
            continue
        key, sep, value = line.partition(":")
        if sep:
            info.setdefault(key.strip(), value.strip())
    return info


def run_stamp(cache_key: str, commit: str, *, measured: Iterable[str] | None = None) -> str:
    """What every published report opens with, so a figure can be traced: date, commit, config hash, CPU.

    ``measured``: the commits of the runs the report measured (its input stages' manifests; '' for
    a manifest written before manifests carried one, shown as ``unknown``), named once each after
    the CPU; None leaves them out.
    """
    line = f"{datetime.date.today().isoformat()}, commit `{commit}`, config hash `{cache_key}`, CPU {cpu_model()}"
    if measured is None:
        return line
    commits = list(dict.fromkeys(c or "unknown" for c in measured)) or ["unknown"]
    return line + f"; measured by stages run at commit{'s' if len(commits) > 1 else ''} " + ", ".join(f"`{c}`" for c in commits)
