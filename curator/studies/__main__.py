"""``python -m curator.studies``: (re)write every generated pipeline file; ``--check`` fails when one is stale."""

from __future__ import annotations

import argparse

from curator.studies import __doc__ as package_doc
from curator.studies import files


def main() -> None:
    ap = argparse.ArgumentParser(prog="python -m curator.studies", description=(package_doc or "").splitlines()[0])
    ap.add_argument("--check", action="store_true", help="Fail when the committed files are stale.")
    args = ap.parse_args()
    generated = files()
    stale = [str(p) for p, text in generated.items() if not p.exists() or p.read_text() != text]
    if args.check:
        raise SystemExit(f"stale: {stale}; run python -m curator.studies" if stale else 0)
    for p, text in generated.items():
        p.write_text(text)
        print(f"wrote {p}")


if __name__ == "__main__":
    main()
