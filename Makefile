# Two entry points for a new machine: `make demo` and `make test`. Each creates .venv first.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
OUT ?= out/demo

.PHONY: venv demo test clean

VENDOR := src/shapespace/explorer/static/vendor

$(BIN)/shapespace: pyproject.toml constraints.txt web/package-lock.json
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	# constraints.txt: the exact versions we test with (torch's CPU wheel); pyproject has ranges
	$(BIN)/pip install -q -c constraints.txt -e '.[test]'
	# the explorer's front-end modules: from npm (pinned by the lock file), never from a CDN
	npm ci --prefix web --no-audit --no-fund --loglevel=error
	mkdir -p $(VENDOR)
	cp web/node_modules/three/build/three.module.min.js $(VENDOR)/three.module.js
	cp web/node_modules/three/examples/jsm/controls/OrbitControls.js $(VENDOR)/OrbitControls.js
	# three.js's glTF reader, to check exported walks play in a viewer that is not ours
	mkdir -p $(VENDOR)/loaders $(VENDOR)/utils
	cp web/node_modules/three/examples/jsm/loaders/GLTFLoader.js $(VENDOR)/loaders/GLTFLoader.js
	cp web/node_modules/three/examples/jsm/utils/BufferGeometryUtils.js $(VENDOR)/utils/BufferGeometryUtils.js
	touch $@

venv: $(BIN)/shapespace

demo: venv
	$(BIN)/shapespace demo --out $(OUT) --explore

# one worker per core; a file's tests stay together (its module fixtures are built once)
test: venv
	$(BIN)/python -m pytest tests -n auto --dist loadfile

clean:
	rm -rf $(VENV) out
