"""``python -m curator.studies``: (re)write every generated pipeline file; ``--check`` fails when one is stale."""

from __future__ import annotations

import argparse

from curator.studies import __doc__ as package_doc
from curator.studies import files


def main() -> None:
    ap = argparse.ArgumentParser(prog="python -m curator.studies", description=(package_doc or "").splitlines()[0])
    ap.add_argument("--check", action="store_true", help="Fail when the committed files are stale.")
    ap.add_argument("--regime-partial", metavar="WORKDIR", help="Instead: write a run file of the regime study's cells finished "
                    "in WORKDIR (its report is the partial regime report) to --out.")
    ap.add_argument("--out", default="-", help="--regime-partial: where to write the run file (default: standard output).")
    args = ap.parse_args()
    if args.regime_partial:
        return write_regime_partial(args.regime_partial, args.out)
    generated = files()
    stale = [str(p) for p, text in generated.items() if not p.exists() or p.read_text() != text]
    if args.check:
        raise SystemExit(f"stale: {stale}; run python -m curator.studies" if stale else 0)
    for p, text in generated.items():
        p.write_text(text)
        print(f"wrote {p}")


def write_regime_partial(workdir: str, out: str) -> None:
    from pathlib import Path

    from curator.studies.regime import render_partial

    if not Path(workdir).is_dir():
        raise SystemExit(f"--regime-partial {workdir}: no such folder; give the regime study's workdir (runs/regime)")
    try:
        text = render_partial(workdir)
    except ValueError as e:
        raise SystemExit(f"--regime-partial {workdir}: {e}") from None
    if out == "-":
        print(text, end="")
    else:
        Path(out).write_text(text)
        print(f"wrote {out}")


if __name__ == "__main__":
    main()
