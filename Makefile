PY ?= python3

.PHONY: install test bench bench-80h bench-80h-closed bench-calibration fuzz dbc clean

install:
	$(PY) -m pip install -e '.[test]'

test:
	$(PY) -m pytest -q

# Benchmarks print figures (real-time factor and peak RSS per link and FSW, FSW CPU per simulated
# second, link throughput, corrector accuracy); they assert nothing.
bench:
	$(PY) bench/realtime_factor.py --duration 3600
	$(PY) bench/realtime_factor.py --profile profiles/ea_closed_loop.toml --duration 3600 --link serial canfd --fsw build47 build49
	@# the closed loop's harness alone: the C example FSW answers each cycle at almost no cost
	if command -v cc >/dev/null; then $(MAKE) -s -C examples/c_fsw && $(PY) bench/realtime_factor.py \
		--profile profiles/ea_closed_loop.toml --duration 1200 --link serial --fsw examples/c_fsw/minimal_fsw; \
		else echo "no C compiler: the closed loop's harness-alone line is left out"; fi
	$(PY) bench/closed_loop_cost.py
	$(PY) bench/fsw_cost.py
	$(PY) bench/link_throughput.py
	$(PY) bench/corrector_accuracy.py
	$(PY) bench/coast_limit.py

# The 290,000 s EA-spin run (profiles/ea_80h.toml) against its first hour: wall time, real-time
# factor, peak RSS of every process, MCAP bytes per simulated second.
bench-80h:
	$(PY) bench/bench_80h.py --fsw build49 ours build47

# The same for the closed loop (profiles/ea_80h_closed_loop.toml: to MET 290,000, bias estimation
# off, 4 h more), keeping the recordings and reports (Figs 2, 3, 12, 13) in out/80h-closed; both FSWs at
# once (each run is about one core: its two processes take turns).
bench-80h-closed:
	$(PY) bench/bench_80h.py --profile profiles/ea_80h_closed_loop.toml --fsw build49 build47 --out out/80h-closed --parallel

# The ground calibration over 20 seeds of the Table 5 maneuver (profiles/calibration_2005.toml, build49):
# per parameter the seeds within 3 sigma of truth, and the ensemble NEES against its 95 % interval,
# with the ground's own IMU tags and with build49's (~2-4 min per seed).
bench-calibration:
	$(PY) bench/calibration_seeds.py --seeds 20 --tags imu fsw

# Fuzz every decoder (serial stream, CAN FD, classic-CAN reassembly, Message.decode) with 10^6 cases
# each: crashes, misdecodes (messages delivered that were never sent) and peak memory per decoder;
# exits 1 on a crash or a misdecode the checks guarantee against. The CI tests run a bounded
# campaign (tests/test_icd_fuzz.py).
fuzz:
	$(PY) bench/fuzz.py --cases 1000000 --jobs 2

# Regenerate the DBC from the message tables in icd/messages.py.
dbc:
	$(PY) -m icd.dbc

clean:
	rm -rf out build *.egg-info .pytest_cache
