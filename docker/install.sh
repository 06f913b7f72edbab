#!/bin/sh
# install.sh: the install steps of docker/Dockerfile, run verbatim by .ci/docker-smoke too.
#   sh docker/install.sh build   SRC WHEELS   wheels of crossgen[service] and its dependencies
#   sh docker/install.sh runtime SRC WHEELS   install them offline, add the shipped model, no torch
set -eu
step=$1
src=${2:-.}
wheels=${3:-/wheels}
case "$step" in
  build)
    python -m pip wheel --quiet --wheel-dir "$wheels" "$src[service]"
    ;;
  runtime)
    python -m pip install --quiet --no-index --find-links "$wheels" "crossgen[service]"
    pkg=$(python -c "import crossgen, os; print(os.path.dirname(crossgen.__file__))")
    if [ -f "$src/models/default/model.json" ]; then
      mkdir -p "$pkg/models"
      cp -r "$src/models/default" "$pkg/models/default"
    fi
    if python -c "import torch" 2>/dev/null; then
      echo "install.sh: torch must not be installed in the runtime image" >&2
      exit 1
    fi
    python -c "import crossgen, service.app, sys; assert 'torch' not in sys.modules"
    ;;
  *)
    echo "usage: install.sh build|runtime SRC WHEELS" >&2
    exit 2
    ;;
esac
