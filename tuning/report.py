"""``tune --report``: a study's trials as CSV and Optuna's plots (matplotlib backend), and its best trial.

Writes into a report directory (default ``<run-dir>/<study>/report/``):

- ``trials.csv``: one row per trial (number, state, value, times, ``params_*``, ``user_attrs_*``), the columns of
  Optuna's ``study.trials_dataframe()`` written with the standard library (pandas is not a dependency);
- ``optimization_history.png``, ``param_importances.png``, ``parallel_coordinate.png``: Optuna's
  ``optuna.visualization.matplotlib`` plots. Importances use Optuna's default fANOVA evaluator when scikit-learn is
  installed, else PED-ANOVA (no extra dependency); they need at least two completed trials.

The directory holds a marker file; an existing directory without it that holds anything but these files is refused
and left untouched (your files are never overwritten).
"""

from __future__ import annotations

import csv
import io
import json
import os
import warnings
from pathlib import Path
from typing import Any

import optuna
from optuna.trial import TrialState

from sb3_hcmix.serialization import atomic_path

REPORT_MARKER = ".sb3-hcmix-report"
CSV_NAME = "trials.csv"
PLOTS = ("optimization_history", "param_importances", "parallel_coordinate")
_OURS = {REPORT_MARKER, CSV_NAME, *(f"{p}.png" for p in PLOTS)}


def _claim(path: Path) -> None:
    if os.path.lexists(path):
        if not path.is_dir():
            raise FileExistsError(f"report directory {str(path)!r} exists and is not a directory; choose another "
                                  "--report-dir")
        foreign = sorted(e.name for e in path.iterdir() if e.name not in _OURS and not e.name.startswith(".tmp-"))
        if foreign and not (path / REPORT_MARKER).is_file():
            raise FileExistsError(f"report directory {str(path)!r} holds files not written by --report "
                                  f"({', '.join(foreign[:5])}); it is left untouched: choose another --report-dir")
    path.mkdir(parents=True, exist_ok=True)
    (path / REPORT_MARKER).write_text("written by sb3-hcmix tune --report\n")


def _write_atomic(path: Path, data: bytes) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def _cell(value: Any) -> Any:
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return json.dumps(value, sort_keys=True, default=str)


def trials_csv(study: optuna.Study) -> str:
    """The study's trials as CSV text (the columns of ``trials_dataframe()``)."""
    trials = study.get_trials(deepcopy=False)
    params = sorted({k for t in trials for k in t.params})
    attrs = sorted({k for t in trials for k in t.user_attrs})
    header = ["number", "value", "datetime_start", "datetime_complete", "duration_s",
              *(f"params_{k}" for k in params), *(f"user_attrs_{k}" for k in attrs), "state"]
    buf = io.StringIO()
    writer = csv.writer(buf)
    writer.writerow(header)
    for t in trials:
        duration = (t.datetime_complete - t.datetime_start).total_seconds() \
            if t.datetime_complete is not None and t.datetime_start is not None else None
        writer.writerow([t.number, t.value, t.datetime_start, t.datetime_complete, duration,
                         *(_cell(t.params.get(k)) for k in params), *(_cell(t.user_attrs.get(k)) for k in attrs),
                         t.state.name])
    return buf.getvalue()


def _importance_evaluator() -> Any:
    try:
        import sklearn  # noqa: F401  (Optuna's default fANOVA evaluator needs it)
    except ImportError:
        return optuna.importance.PedAnovaImportanceEvaluator()
    return None  # Optuna's default


def write_report(study: optuna.Study, out: str | os.PathLike[str]) -> dict[str, Any]:
    """Write ``trials.csv`` and the plots into ``out``; return ``{"files": [...], "skipped": {plot: reason}}``."""
    import matplotlib

    matplotlib.use("Agg")  # files only
    import matplotlib.pyplot as plt
    from optuna.visualization import matplotlib as ovm

    path = Path(out)
    _claim(path)
    _write_atomic(path / CSV_NAME, trials_csv(study).encode())
    files, skipped = [str(path / CSV_NAME)], {}
    complete = [t for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))]
    makers = {
        "optimization_history": lambda: ovm.plot_optimization_history(study),
        "param_importances": lambda: ovm.plot_param_importances(study, evaluator=_importance_evaluator()),
        "parallel_coordinate": lambda: ovm.plot_parallel_coordinate(study),
    }
    needs = {"optimization_history": 1, "param_importances": 2, "parallel_coordinate": 1}
    for name, make in makers.items():
        if len(complete) < needs[name]:
            skipped[name] = f"needs {needs[name]} completed trial(s), the study has {len(complete)}"
            continue
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # Optuna marks its matplotlib plots experimental
                ax = make()
            fig = (ax.flat[0] if hasattr(ax, "flat") else ax).figure
            fig.set_size_inches(9, 5.5)
            fig.tight_layout()
            buf = io.BytesIO()
            fig.savefig(buf, format="png", dpi=110)
            plt.close(fig)
        except (ValueError, RuntimeError, ImportError) as exc:
            skipped[name] = f"{type(exc).__name__}: {exc}"
            continue
        _write_atomic(path / f"{name}.png", buf.getvalue())
        files.append(str(path / f"{name}.png"))
    return {"files": files, "skipped": skipped}
