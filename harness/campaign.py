"""The Dask side of a Monte Carlo campaign: the cluster its seeds run on, and what makes it
resumable (campaign.json names the campaign; a seed with a finished summary.json is done)."""
from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from distributed import Client, LocalCluster

from harness.ensemble import EXIT_BROKEN, EXIT_FAIL, EXIT_PASS, RunOutcome
from harness.report import SERIES_FILE
from icd.errors import HilError

LOOPBACK = "127.0.0.1"       # the embedded cluster's scheduler, workers and nothing else
CONNECT_TIMEOUT_S = 10


class CampaignError(HilError):
    """The output folder holds another campaign, or the scheduler cannot be reached."""


@contextmanager
def cluster_client(options) -> Iterator[Client]:
    """A client of options.scheduler, or of an embedded LocalCluster of options.jobs single-threaded
    worker processes on loopback (no dashboard)."""
    if options.scheduler:
        try:
            client = Client(options.scheduler, timeout=CONNECT_TIMEOUT_S)
        except OSError as err:
            raise CampaignError(f"cannot reach the Dask scheduler {options.scheduler}: {err}") from None
        with client:
            yield client
        return
    with LocalCluster(n_workers=options.jobs, threads_per_worker=1, processes=True, host=LOOPBACK,
                      dashboard_address=None, silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
        yield client


def campaign_identity(options, profile_text: str) -> dict:
    """What makes two runs of a seed the same run (the seed list may grow)."""
    return {"profile_sha256": hashlib.sha256(profile_text.encode()).hexdigest(), "fsw": options.fsw,
            "fsw_cmd": options.fsw_cmd, "link": options.link, "classic_can": options.classic_can,
            "clock": options.clock, "duration": options.duration, "link_args": list(options.extra_args)}


def check_campaign(options, path: Path, profile_text: str) -> None:
    """Resume only the same campaign: refuse a folder whose campaign.json differs."""
    identity = campaign_identity(options, profile_text)
    if path.exists():
        before = json.loads(path.read_text())
        differs = sorted(k for k in identity if before.get(k) != identity[k])
        if differs:
            raise CampaignError(f"{path.parent} holds another campaign ({', '.join(differs)} differ): "
                                "give another --out, or remove it")
    path.write_text(json.dumps(identity, indent=2))


def finished(options, seed: int) -> RunOutcome | None:
    """The outcome of a seed run before, or None if it must run (never ran, bad input, interrupted)."""
    folder = Path(options.out_dir) / f"seed_{seed}"
    try:
        summary = json.loads((folder / "summary.json").read_text())
    except (OSError, ValueError):
        return None
    if str(summary.get("broken") or "").startswith("interrupted"):
        return None
    code = EXIT_BROKEN if summary.get("broken") else (EXIT_PASS if summary.get("passed") else EXIT_FAIL)
    return RunOutcome(seed, code, str(folder), float(summary.get("wall_seconds") or 0.0), summary)


def store(outcome: RunOutcome, options) -> RunOutcome:
    """Bring a worker's results into the campaign folder (a remote worker wrote them on its own disk)."""
    folder = Path(options.out_dir) / f"seed_{outcome.seed}"
    folder.mkdir(parents=True, exist_ok=True)
    if outcome.summary is not None and not (folder / "summary.json").exists():
        (folder / "summary.json").write_text(json.dumps(outcome.summary, indent=2))
    if outcome.series_bytes is not None and not (folder / SERIES_FILE).exists():
        (folder / SERIES_FILE).write_bytes(outcome.series_bytes)
    return RunOutcome(outcome.seed, outcome.exit_code, str(folder), outcome.wall_s, outcome.summary)
