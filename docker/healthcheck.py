"""healthcheck.py: exit 0 when the API answers /healthz (the image's HEALTHCHECK)."""

import os
import sys
import urllib.request

port = os.environ.get("CROSSGEN_PORT", "8000")
try:
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=5) as r:
        sys.exit(0 if r.status == 200 else 1)
except OSError:
    sys.exit(1)
