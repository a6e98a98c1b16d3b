# Two entry points for a new machine: `make demo` and `make test`. Each creates .venv first.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
OUT ?= out/demo

.PHONY: venv vendor demo test clean

# The explorer's three.js modules are committed in $(VENDOR) (with three.js's MIT LICENSE), so
# that `pip install` (a wheel, an sdist, a git URL) gives a working explorer without Node/npm.
# web/package-lock.json stays their source: `make vendor` refreshes the copies from it, and
# tests/test_packaging.py checks they are byte-identical to the lock file's package (against
# web/node_modules, which the venv target installs with `npm ci` for that check alone).
VENDOR := src/shapespace/explorer/static/vendor
NPM_CI := npm ci --prefix web --no-audit --no-fund --loglevel=error

$(BIN)/shapespace: pyproject.toml constraints.txt web/package-lock.json
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	# constraints.txt: the exact versions we test with (torch's CPU wheel, the explorer's web
	# stack...); pyproject has ranges
	$(BIN)/pip install -q -c constraints.txt -e '.[test]'
	# the lock file's packages (from npm, never from a CDN), for the test of the vendored copies
	$(NPM_CI)
	touch $@

# after changing web/package.json (npm install three@X --prefix web): copy the lock file's
# modules into the package, then commit them (the test of the copies says when they are stale)
vendor:
	$(NPM_CI)
	mkdir -p $(VENDOR)/loaders $(VENDOR)/utils
	cp web/node_modules/three/LICENSE $(VENDOR)/LICENSE
	cp web/node_modules/three/build/three.module.min.js $(VENDOR)/three.module.js
	cp web/node_modules/three/examples/jsm/controls/OrbitControls.js $(VENDOR)/OrbitControls.js
	# three.js's glTF reader, to check exported walks play in a viewer that is not ours
	cp web/node_modules/three/examples/jsm/loaders/GLTFLoader.js $(VENDOR)/loaders/GLTFLoader.js
	cp web/node_modules/three/examples/jsm/utils/BufferGeometryUtils.js $(VENDOR)/utils/BufferGeometryUtils.js

venv: $(BIN)/shapespace

demo: venv
	$(BIN)/shapespace demo --out $(OUT) --explore

# one worker per core; a file's tests stay together (its module fixtures are built once)
test: venv
	$(BIN)/python -m pytest tests -n auto --dist loadfile

clean:
	rm -rf $(VENV) out
