"""A run's analysis, streamed: every SecondRecord goes to the scorer, the figures' envelopes and the
attitude series file as it closes, live in `hil run` and from the recording in `hil report`, so
both give the same reports in memory that does not grow with the run's length. Records are
scored in batches of BATCH_FRAMES consecutive frames, the same in both."""
from __future__ import annotations

from pathlib import Path

from harness.profile import Profile, ProfileError, parse_profile
from harness.recording import Event, RunReader, SecondRecord
from harness.recording.batch import RecordBatch, batches
from harness.report import SERIES_FILE, FigureData, RecordingInfo, SeriesWriter, write_reports
from harness.scoring import Scorer, ScoringSetup, Summary
from harness.dispersions import disperse
from harness.scoring.faults import injected_faults
from harness.scoring.notes import CalibrationGap

# A batch is scored in one go (~2 ms) while the FSW works on the ~2.6 ms of frames in flight
# (writer.BATCH_FRAMES); 128 frames took ~8 ms and starved it. Regrouping the sums moves metrics
# at the 1e-12 level only.
BATCH_FRAMES = 32


def scoring_setup(profile: Profile, metadata: dict[str, str]) -> ScoringSetup:
    """From the profile and the run's metadata (what `hil report` reads back from the recording)."""
    seed = metadata.get("seed")
    try:
        seed = int(seed) if seed not in (None, "") else None
    except ValueError:
        seed = None
    start = metadata.get("start_met")
    return ScoringSetup(float(start) if start not in (None, "") else float(profile.run.start_met),
                        profile.scoring.warmup_s, profile.scoring.attitude_warmup_s, profile.criteria,
                        profile=str(metadata.get("profile_name") or profile.run.name), fsw=str(metadata.get("fsw", "")),
                        link=str(metadata.get("link", "")), clock=str(metadata.get("clock", "")), seed=seed,
                        faults=injected_faults(profile),
                        calibration=CalibrationGap.of(disperse(profile, seed)[0] if seed is not None else profile),
                        closed_loop=profile.closed_loop, commands=profile.commands)


class RunAnalysis:
    def __init__(self, setup: ScoringSetup, span_s: float, out_dir: Path, figures: bool = True) -> None:
        """figures False: report.html without plots (their envelopes not even kept)."""
        self.out = Path(out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        self.scorer = Scorer(setup)
        self.figures = FigureData(setup.start_met, span_s, self.scorer.t0, setup.start_met + self.scorer.attitude_warmup_s,
                                  self.scorer.timeline) if figures else None
        self.series = SeriesWriter(self.out / SERIES_FILE)
        self._batch: list[SecondRecord] = []

    def add(self, record: SecondRecord) -> None:
        self._batch.append(record)
        if len(self._batch) >= BATCH_FRAMES:
            self._process()

    def _process(self) -> None:
        if self._batch:
            batch, self._batch = RecordBatch(self._batch), []
            derived = self.scorer.add(batch)
            if self.figures is not None:
                self.figures.add(batch, derived)
            self.series.add(derived.attitude)

    def finish(self, events: list[Event], rec: RecordingInfo) -> tuple[Summary, dict[str, Path]]:
        self._process()
        self.series.close()
        summary = self.scorer.summary(events, rec.complete)
        if self.figures is not None:
            self.figures.rate_floor = summary.metrics.get("rate_noise_floor_deg_s")
        paths = write_reports(rec, summary, self.figures, self.out)
        if self.series.rows:
            paths["attitude_series"] = self.series.path
        else:
            self.series.path.unlink(missing_ok=True)
        return summary, paths


def score_recording(mcap_path: Path, setup: ScoringSetup) -> Summary:
    """Only the Summary of a recording (no reports), batched as the analysis batches."""
    reader = RunReader(mcap_path)
    scorer = Scorer(setup)
    for batch in batches(reader.records(), BATCH_FRAMES):
        scorer.add(batch)
    return scorer.summary(reader.events, reader.complete)


def analyse_recording(mcap_path: Path, out_dir: Path, figures: bool = True) -> tuple[Summary, dict[str, Path]]:
    """`hil report`: score a recorded run again from its MCAP alone (profile from the metadata)."""
    reader = RunReader(mcap_path)
    meta = reader.read_metadata()
    if "profile_text" not in meta:
        raise ProfileError(f"{mcap_path}: no profile in the recording's metadata")
    profile = parse_profile(meta["profile_text"], meta.get("profile_path", str(mcap_path)))
    span = float(meta.get("duration_s") or profile.run.duration_s)
    analysis = RunAnalysis(scoring_setup(profile, meta), span, out_dir, figures)
    for record in reader.records():
        analysis.add(record)
    info = RecordingInfo(str(mcap_path), reader.metadata, reader.versions, reader.complete)
    summary, paths = analysis.finish(reader.events, info)
    return summary, {"mcap": Path(mcap_path), **paths}
