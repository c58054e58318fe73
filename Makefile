PY ?= python3

.PHONY: install test bench dbc clean

install:
	$(PY) -m pip install -e '.[test]'

test:
	$(PY) -m pytest -q

# Benchmarks print figures (real-time factor per link, link throughput, recorder, corrector accuracy).
bench:
	$(PY) bench/realtime_factor.py
	$(PY) bench/link_throughput.py
	$(PY) bench/recorder_throughput.py
	$(PY) bench/corrector_accuracy.py

# Regenerate the DBC from the message tables in icd/messages.py.
dbc:
	$(PY) -m icd.dbc

clean:
	rm -rf out build *.egg-info .pytest_cache
