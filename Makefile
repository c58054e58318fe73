PY ?= python3

.PHONY: install test bench bench-80h dbc clean

install:
	$(PY) -m pip install -e '.[test]'

test:
	$(PY) -m pytest -q

# Benchmarks print figures (real-time factor and peak RSS per link and FSW, FSW CPU per simulated
# second, link throughput, corrector accuracy); they assert nothing.
bench:
	$(PY) bench/realtime_factor.py --duration 3600
	$(PY) bench/fsw_cost.py
	$(PY) bench/link_throughput.py
	$(PY) bench/corrector_accuracy.py

# The 290,000 s EA-spin run (profiles/ea_80h.toml) against its first hour: wall time, real-time
# factor, peak RSS of every process, MCAP bytes per simulated second.
bench-80h:
	$(PY) bench/bench_80h.py --fsw build49 ours build47

# Regenerate the DBC from the message tables in icd/messages.py.
dbc:
	$(PY) -m icd.dbc

clean:
	rm -rf out build *.egg-info .pytest_cache
