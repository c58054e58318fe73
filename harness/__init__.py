"""The bench's Python API (docs/API.md):

    import harness
    result = harness.run("paper_burst", fsw="build49", duration=600, out_dir="out/api")
    print(result.passed, result.metrics["time_tag_error_rms_ms"])

Names are imported on first use, so that `import harness` stays cheap for the CLI's fast paths.
"""
from importlib import import_module

_EXPORTS = {
    "run": "harness.api", "load_run": "harness.api", "RecordedRun": "harness.api", "LinkError": "harness.api",
    "load_profile": "harness.profile", "Profile": "harness.profile", "ProfileError": "harness.profile",
    "RunOptions": "harness.options", "RunResult": "harness.options", "Link": "harness.options",
    "Clock": "harness.options", "Framing": "harness.options", "OptionsError": "harness.options",
    "Summary": "harness.scoring", "CriterionResult": "harness.scoring.summary",
    "HilError": "icd.errors",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'harness' has no attribute {name!r}")
    value = getattr(import_module(_EXPORTS[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__
