# Everything runs from the virtualenv at .venv; `make test` and `make demo` create it when needed.
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp

.PHONY: demo test test-fast lint bench clean postgres prometheus lerobot-check

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	# torch and torchvision first, pinned to the releases on this machine's disk (CPU use only).
	# These wheels take about 7 GB in the venv: when the install fails, say where space is short.
	$(PY) -m pip install --quiet torch==2.14.1 torchvision==0.29.1 || \
	  { echo "Installing torch failed; it needs about 7 GB free beside $(VENV). Free space here:"; df -h .; exit 1; }
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/fleet demo

# The store's tests also run against a private PostgreSQL server (Debian's postgresql package):
# installed here when missing and possible (root with apt-get); skipped otherwise.
postgres:
	@ls /usr/lib/postgresql/*/bin/initdb >/dev/null 2>&1 || \
	  { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null && \
	    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends postgresql >/dev/null); } || \
	  echo "PostgreSQL is not installed: its tests will be skipped (apt-get install postgresql)"

# The alert rules are checked with promtool, and a real Prometheus scrapes a live coordinator in
# the tests (Debian's prometheus package): installed here when missing and possible; skipped otherwise.
prometheus:
	@command -v prometheus >/dev/null && command -v promtool >/dev/null || \
	  { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null && \
	    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends prometheus >/dev/null); } || \
	  echo "Prometheus is not installed: its tests will be skipped (apt-get install prometheus)"

# The linter and the formatter (ruff; settings in pyproject.toml): `make test` runs them first.
lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

# Two tests at a time (pytest-xdist; each test has its own ports and folders): many of them wait
# on processes, sockets and servers rather than compute, and one at a time the suite outgrew its
# 15 minutes on 2 cores. The slowest are listed at the end, to keep it within them.
test: $(STAMP) postgres prometheus lint
	$(PY) -m pytest -q --durations=15 -n 2

# The tests not marked slow (every test over 5 s is), two at a time (pytest-xdist; each test has
# its own ports and folders): a quick check while editing, not a substitute for `make test`.
test-fast: $(STAMP) lint
	$(PY) -m pytest -q -m "not slow" -n 2

bench: $(STAMP)
	$(PY) bench/ingest.py

# The check of `fleet export --format lerobot` with the real `lerobot` package (docs/lerobot.md).
# lerobot 0.6 needs Python >= 3.12 and torch < 2.12, so it gets an environment of its own (built
# once; the install pulls torch from the registry, a few minutes). Not part of `make test`.
LEROBOT_VENV := .venv-lerobot
LEROBOT_STAMP := $(LEROBOT_VENV)/.installed-stamp

$(LEROBOT_STAMP):
	test -x $(LEROBOT_VENV)/bin/python || PYENV_VERSION=3.12.1 python3.12 -m venv $(LEROBOT_VENV)
	$(LEROBOT_VENV)/bin/python -m pip install --quiet --upgrade pip
	$(LEROBOT_VENV)/bin/python -m pip install 'lerobot[dataset]>=0.6,<0.7'
	touch $(LEROBOT_STAMP)

lerobot-check: $(STAMP) $(LEROBOT_STAMP)
	$(PY) bench/lerobot_check.py --lerobot-python $(LEROBOT_VENV)/bin/python

clean:
	rm -rf $(VENV) fleet-data .pytest_cache
