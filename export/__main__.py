"""python -m export CHECKPOINT -o models/NAME: write the ONNX graphs and model.json."""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    """Parse the arguments, export, print what was written; exit 2 on bad input."""
    p = argparse.ArgumentParser(prog="python -m export", description=__doc__.splitlines()[0])
    p.add_argument("checkpoint", help="training checkpoint (.pt with 'config' and 'model')")
    p.add_argument("-o", "--outdir", required=True, help="model folder, e.g. models/default")
    p.add_argument("--name", default=None, help="model name (default: the folder name)")
    p.add_argument("--version", default=None, help="model version (default: training step)")
    args = p.parse_args(argv)
    from export.onnx_export import export_checkpoint

    try:
        spec = export_checkpoint(args.checkpoint, args.outdir, name=args.name, version=args.version)
    except ValueError as exc:
        sys.stderr.write(f"export: error: {' '.join(str(exc).split())}\n")
        return 2
    files = [spec["graphs"]["encoder"]["file"], *(g["file"] for g in spec["graphs"]["decoder"])]
    files += [spec["graphs"]["sdf"]["file"], spec["graphs"]["cross_field"]["file"], "model.json"]
    print(f"wrote {args.outdir}: {', '.join(files)} ({spec['name']} {spec['version']})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
