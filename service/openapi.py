"""openapi.py: write the checked-in ``openapi.yaml`` from the app (``python -m service.openapi``).

The document does not depend on settings (keys, limits) or on the backend, so
the file only changes when the API does; a test regenerates it and fails on drift.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import yaml

from crossgen.io import atomic_write

ROOT = Path(__file__).resolve().parents[1]


def render() -> str:
    """The OpenAPI document of the app as YAML text."""
    from service.app import create_app
    from service.config import Settings

    with tempfile.TemporaryDirectory() as tmp:
        app = create_app(Settings(queue="embedded", data_dir=Path(tmp)))
        doc = app.openapi()
        app.state.backend.close()
    return yaml.safe_dump(doc, sort_keys=False, allow_unicode=True, width=100)


def main(argv: list[str] | None = None) -> int:
    """Write (default) or ``--check`` the repository's openapi.yaml."""
    argv = sys.argv[1:] if argv is None else argv
    target = ROOT / "openapi.yaml"
    text = render()
    if "--check" in argv:
        if not target.is_file() or target.read_text() != text:
            sys.stderr.write("openapi.yaml is out of date: run python -m service.openapi\n")
            return 1
        return 0
    atomic_write(target, lambda f: f.write(text.encode()))
    sys.stdout.write(f"wrote {target}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
