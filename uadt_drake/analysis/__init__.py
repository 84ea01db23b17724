"""Study analyses of the paper's section III: sEMG effort (Fig. 5) and usability
questionnaires, SUS and UEQ (Fig. 6).

- :mod:`uadt_drake.analysis.emg`: Myo CSV reader, 500 ms RMS / median frequency,
  per-channel normalisation, freehand vs teleoperated comparison, Fig. 5(b, c).
- :mod:`uadt_drake.analysis.questionnaires`: SUS and UEQ readers, scoring and plots.
- :mod:`uadt_drake.analysis.examples`: synthetic example files.
- :mod:`uadt_drake.analysis.errors`: :class:`DataError` (file, row, column) and the
  all-or-nothing output writer.
"""

from uadt_drake.analysis.errors import DataError

# Submodule names are resolved lazily (PEP 562) so that ``python -m uadt_drake.analysis.examples``
# does not import the module twice.
_EXPORTS = {
    "emg": ["EmgRecording", "analyze_emg", "compare_conditions", "median_frequency", "plot_emg",
            "read_myo_csv", "segment_rms", "segments"],
    "questionnaires": ["analyze_sus", "analyze_ueq", "plot_sus", "plot_ueq", "read_sus_csv", "read_ueq_csv",
                       "sus_scores", "ueq_scores"],
    "examples": ["write_example_data"],
}
_WHERE = {name: module for module, names in _EXPORTS.items() for name in names}
__all__ = ["DataError"] + [name for names in _EXPORTS.values() for name in names]


def __getattr__(name):
    if name in _WHERE:
        import importlib

        return getattr(importlib.import_module(f"{__name__}.{_WHERE[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + list(_WHERE))
