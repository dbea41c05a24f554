# The two commands: `make demo` and `make test`. Each sets everything up itself on a fresh machine:
# .venv with pinned Python packages, node_modules (three.js, glTF validator) and, for the browser test,
# Debian's chromium (installed with apt-get when running as root, as CI does).
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
NODE_STAMP := node_modules/.installed
CHROMIUM := /usr/bin/chromium
VIEWER_STATIC := src/transfer4d/viewer/static
VIEWER_BUNDLE := $(VIEWER_STATIC)/t4d-viewer.bundle.js

.PHONY: demo test lint setup browser clean

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade "pip==25.3"
	$(BIN)/python -m pip install -q -c constraints.txt -e ".[test,cluster]"
	touch $(STAMP)

$(NODE_STAMP): package.json package-lock.json
	npm ci --no-audit --no-fund --loglevel=error
	touch $(NODE_STAMP)

# three.js + the viewer's code as one classic script, so the page also works when opened from disk.
$(VIEWER_BUNDLE): $(NODE_STAMP) $(VIEWER_STATIC)/main.js $(VIEWER_STATIC)/plots.js
	node_modules/.bin/esbuild $(VIEWER_STATIC)/main.js --bundle --format=iife --minify --target=es2020 \
	  --legal-comments=none --log-level=warning --outfile=$@

browser:
	@if [ ! -x $(CHROMIUM) ]; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    echo "installing Debian chromium for the browser test"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; \
	  else echo "warning: $(CHROMIUM) missing and not root: the browser test will be skipped"; fi; \
	fi

setup: $(STAMP) $(NODE_STAMP) $(VIEWER_BUNDLE)

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks

test: setup browser lint
	$(BIN)/python -m pytest -q -n 2 -m "not slow"

demo: setup
	$(BIN)/t4d demo -o demo-output

clean:
	rm -rf demo-output .pytest_cache
