"""One experiment run = one directory, written atomically, so that a sweep can always be resumed.

A *train run* (algorithm, setting, seed) lives in ``<root>/<key>/`` with

- ``spec.json``: everything that defines the run (algorithm, full :class:`env.AeBSConfig`, hyperparameters,
  timesteps, seed, evaluation settings); ``config.json`` and ``hyperparams.json`` repeat two parts of it for
  convenience;
- ``model.zip``: the trained SB3 model (``sb3_hcmix.algorithms.load_model`` reloads it);
- ``metrics.json``: the learning curve, the final evaluation (docs/MODEL.md §9, per episode) and the wall times;
- ``done.json``: written last. **A run is finished iff its directory holds a valid done.json.**
- ``.sb3-hcmix-run``: written first. **Only a directory that holds it (or is empty) is ever replaced**; anything
  else found at a run's path (a user's folder given as ``--out``) is refused and left untouched
  (:func:`check_replaceable_run`). Sweep output directories get ``.sb3-hcmix-output`` (:func:`claim_output_dir`).

Atomicity: a run is built in a hidden sibling ``.<name>.tmp-<host>-<pid>`` and moved into place with one
``os.replace`` only once ``done.json`` is in it, so the final directory either does not exist, or is complete.
A crash or Ctrl-C therefore never leaves a corrupt run under its final name; a half-built temp directory is removed
on the way out (or, after ``kill -9``, by the next command on the same host). A final directory *without*
``done.json`` (copied by hand, or left by an older version) is treated as unfinished and redone.

A *reference job* (docs/MODEL.md §5/§9: random, k-means and optimized layouts on the evaluation episodes of a setting)
is one JSON file ``<root>/references/<setting>/<hash>.json``, written to a temp file and ``os.replace``-d too; it is
the on-disk cache of the slow optimizer.

Keys are derived from the content of the spec (a hash of the config, the hyperparameters, the budget and the
evaluation settings), so changing any option gives a new run instead of silently reusing an old one, while the
same setting reached from two figures (e.g. the default configuration appears in every sweep) is run only once.

Timesteps are *environment steps* for every algorithm. IDDPG's SB3 model counts one timestep per agent slot
(``n_aebs`` per environment step, see :mod:`sb3_hcmix.iddpg`), so its budget, ``learning_starts`` and
``buffer_size`` are multiplied by ``n_aebs``: every algorithm sees the same number of environment steps, the same
warm-up and a replay memory spanning the same number of environment steps (one gradient step per env step).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import platform
import re
import shutil
import socket
import time
import uuid
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from env import AeBSConfig
from env.references import OPTIMIZER_TIME_LIMIT_S
from sb3_hcmix.presets import legacy_spelling, normalize_preset
from sb3_hcmix.serialization import content_hash, to_jsonable

#: Marker file that defines "this run is finished".
DONE_FILE = "done.json"
#: Written first into every run directory: a directory is only ever replaced if it holds this (or is empty).
RUN_MARKER = ".sb3-hcmix-run"
#: Written first into the output directory of a sweep (``compare``, ``reproduce``): files are only written into
#: an existing directory that holds it, is empty, or holds nothing but what a sweep writes.
OUTPUT_MARKER = ".sb3-hcmix-output"
#: Every name a run directory of ours holds (``evaluate`` adds evaluation.json and, outside a sweep, references/).
_RUN_ENTRIES = frozenset({RUN_MARKER, "spec.json", "config.json", "hyperparams.json", "model.zip", "model.tmp.zip",
                          "metrics.json", DONE_FILE, "evaluation.json", "references", "checkpoints"})
#: Subdirectory of a run with the ``train --checkpoint-every`` models and replay buffers.
CHECKPOINT_DIR = "checkpoints"
#: Reset seed of the first evaluation episode (kept far from the training seeds 0, 1, 2, ...).
DEFAULT_EVAL_SEED = 100_000
#: Version of the on-disk layout; bump it if the content of metrics.json changes incompatibly.
FORMAT_VERSION = 1

_DEFAULT_CONFIG = AeBSConfig().to_dict()


# ============================================================================================== small helpers
def _hostname() -> str:
    """This machine's name, reduced to characters that are safe in file names."""
    return re.sub(r"[^A-Za-z0-9_.-]", "_", socket.gethostname()) or "host"


def pid_alive(pid: int) -> bool:
    """Whether a process with this id exists on this machine (signal 0 checks without sending anything)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


def write_json_atomic(path: str | os.PathLike[str], data: Any) -> None:
    """Write ``data`` as JSON to ``path`` atomically: temp file in the same directory, fsync, ``os.replace``.

    Readers see either the old file or the complete new one, never a truncated file (POSIX rename semantics).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{_hostname()}-{os.getpid()}-{uuid.uuid4().hex[:6]}")
    try:
        with open(tmp, "w", encoding="utf-8") as fh:
            json.dump(to_jsonable(data), fh, indent=1, allow_nan=False)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


def read_json(path: str | os.PathLike[str]) -> Any:
    """Parse a JSON file (``None`` values stand for NaN, see :func:`sb3_hcmix.serialization.to_jsonable`)."""
    with open(path, encoding="utf-8") as fh:
        return json.load(fh)


def _tmp_name(final: Path) -> Path:
    return final.with_name(f".{final.name}.tmp-{_hostname()}-{os.getpid()}")


_TMP_RE = re.compile(r"^\.(?P<name>.+)\.tmp-(?P<host>[A-Za-z0-9_.-]+?)-(?P<pid>\d+)(?:-[0-9a-f]+)?$")


def cleanup_stale_tmp(directory: str | os.PathLike[str]) -> int:
    """Remove temp files / directories left in ``directory`` by dead processes *of this host*; return how many.

    Temp names carry the host and pid of their writer; on another host a pid says nothing, so only this host's
    leftovers are removed (another machine's in-progress run on a shared filesystem is left alone).
    """
    directory = Path(directory)
    if not directory.is_dir():
        return 0
    host, removed = _hostname(), 0
    for entry in directory.iterdir():
        m = _TMP_RE.match(entry.name)
        if not m or m["host"] != host or pid_alive(int(m["pid"])):
            continue
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry, ignore_errors=True)
        else:
            with contextlib.suppress(FileNotFoundError):
                entry.unlink()
        removed += 1
    return removed


# ============================================================================================== ownership
def _is_our_tmp(name: str) -> bool:
    return _TMP_RE.match(name) is not None


def _foreign_run_entries(path: Path) -> list[str]:
    return sorted(e.name for e in path.iterdir() if e.name not in _RUN_ENTRIES and not _is_our_tmp(e.name))


def check_replaceable_run(path: str | os.PathLike[str]) -> None:
    """Refuse (``FileExistsError``) to replace ``path`` unless it is absent, empty, or a run directory of ours.

    Ours: it holds :data:`RUN_MARKER` (or, written by an older version, a ``spec.json`` of kind ``train``) and
    nothing but the files a run writes. A user's folder given as ``--out`` by mistake is thus never deleted.
    """
    path = Path(os.path.abspath(path))
    here = Path.cwd().resolve()
    if path == here or path in here.parents:
        raise FileExistsError(f"run directory {str(path)!r} is the current directory or one of its parents; "
                              "choose a new directory, e.g. runs/<name>")
    if not os.path.lexists(path):
        return
    if path.is_symlink() or not path.is_dir():
        raise FileExistsError(f"run directory {str(path)!r} exists and is not a directory; it is left untouched, "
                              "choose another output path")
    entries = [e.name for e in path.iterdir()]
    if not entries:
        return
    ours = (path / RUN_MARKER).is_file()
    if not ours:
        with contextlib.suppress(OSError, ValueError):
            spec = read_json(path / "spec.json")
            ours = isinstance(spec, dict) and spec.get("kind") == "train"
    foreign = _foreign_run_entries(path)
    if not ours or foreign:
        what = f"holds files that are not part of a run ({', '.join(foreign[:5])}{', ...' if len(foreign) > 5 else ''})" \
            if foreign else "is not a run directory of sb3-hcmix"
        raise FileExistsError(f"{str(path)!r} {what}; it is left untouched: choose another output directory "
                              "(or move those files away)")


_OUTPUT_ENTRY_RE = re.compile(r"^(runs|references|queue\.journal|run_info\.json|compare\.(csv|json)|"
                              r"learning_curves\.png|deployment_ee\.png|deployment_maps\.png|"
                              r"fig\d+(_deployment|_episode)?\.(png|csv|json))$")


def claim_output_dir(path: str | os.PathLike[str]) -> Path:
    """Create (or adopt) the output directory of a sweep; write :data:`OUTPUT_MARKER` first; return it.

    An existing directory is used only if it holds the marker, is empty, or holds nothing but what a sweep writes
    (outputs of an older version); anything else raises ``FileExistsError`` and is left untouched, so a sweep never
    overwrites a user's ``compare.csv`` or ``runs/`` folder.
    """
    path = Path(path)
    if os.path.lexists(path):
        if not path.is_dir():
            raise FileExistsError(f"output directory {str(path)!r} exists and is not a directory; choose another --out")
        if not (path / OUTPUT_MARKER).is_file():
            foreign = sorted(e.name for e in path.iterdir()
                             if not _OUTPUT_ENTRY_RE.match(e.name) and not _is_our_tmp(e.name))
            if foreign:
                raise FileExistsError(
                    f"output directory {str(path)!r} is not an sb3-hcmix output (it holds "
                    f"{', '.join(foreign[:5])}{', ...' if len(foreign) > 5 else ''}); it is left untouched: choose "
                    "another --out")
    path.mkdir(parents=True, exist_ok=True)
    if not (path / OUTPUT_MARKER).is_file():
        write_json_atomic(path / OUTPUT_MARKER, {"written_by": "sb3-hcmix", "created_unix": time.time()})
    return path


# ============================================================================================== specs
@dataclass(frozen=True)
class EvalSettings:
    """How a trained policy is evaluated (docs/MODEL.md §9) and how often during training (the learning curve).

    Attributes:
        n_episodes: final evaluation episodes (deterministic actions; §9 asks for >= 10).
        seed: reset seed of the first episode; episode k uses ``seed + k``, the same for every algorithm and seed.
        curve_every: environment steps between learning-curve points (0: only the start and the end).
        curve_episodes: episodes per learning-curve point (the first ``curve_episodes`` of the final ones).
    """

    n_episodes: int = 10
    seed: int = DEFAULT_EVAL_SEED
    curve_every: int = 0
    curve_episodes: int = 3

    def __post_init__(self) -> None:
        for name, minimum in (("n_episodes", 1), ("seed", 0), ("curve_every", 0), ("curve_episodes", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
                raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}")


@dataclass(frozen=True)
class ReferenceSettings:
    """Budget of the reference layouts (:func:`sb3_hcmix.evaluation.reference_scores`).

    Attributes:
        n_random_layouts: random layouts averaged per episode (docs/MODEL.md §5: 500).
        optimizer_budget: starts of the optimizer (spec: 8); ``None`` skips it (fraction of optimized = NaN).
        optimizer_time_limit_s: wall-clock safety net of one optimizer run (``None``: none); the budget is the
            number of starts, so the optimized EE depends only on the seed unless this net binds (the reference
            file's ``optimizer_timed_out`` then says so, and the commands print it).
    """

    n_random_layouts: int = 500
    optimizer_budget: int | None = 8
    optimizer_time_limit_s: float | None = OPTIMIZER_TIME_LIMIT_S

    def __post_init__(self) -> None:
        if isinstance(self.n_random_layouts, bool) or not isinstance(self.n_random_layouts, int) or self.n_random_layouts < 1:
            raise ValueError(f"n_random_layouts must be an int >= 1, got {self.n_random_layouts!r}")
        if self.optimizer_budget is not None and (
            isinstance(self.optimizer_budget, bool) or not isinstance(self.optimizer_budget, int) or self.optimizer_budget < 1
        ):
            raise ValueError(f"optimizer_budget must be an int >= 1 or None, got {self.optimizer_budget!r}")
        limit = self.optimizer_time_limit_s
        if limit is not None and (not isinstance(limit, (int, float)) or not math.isfinite(limit) or limit <= 0):
            raise ValueError(f"optimizer_time_limit_s must be a number > 0 or None, got {limit!r}")


def setting_slug(config: Mapping[str, Any]) -> str:
    """Readable, unique directory name of a configuration: its non-default fields plus a content hash.

    E.g. ``default-1a2b3c4d`` or ``n_aebs=8,scenario=suburban-5e6f7a8b``. The hash covers the full config, so two
    configs never share a name; the readable part is capped so the name stays short.
    """
    diff = [f"{k}={config[k]}" for k in sorted(config) if _DEFAULT_CONFIG.get(k, object()) != config[k]]
    readable = ",".join(diff) if diff else "default"
    readable = re.sub(r"[^A-Za-z0-9_.,=+-]", "_", readable)[:80]
    return f"{readable}-{content_hash(config)}"


def describe_config(config: Mapping[str, Any]) -> str:
    """Short human description of the non-default fields of a config (``"defaults"`` if none)."""
    diff = [f"{k}={config[k]}" for k in sorted(config) if _DEFAULT_CONFIG.get(k, object()) != config[k]]
    return ", ".join(diff) if diff else "defaults"


@dataclass(frozen=True)
class TrainSpec:
    """Everything that defines one training run; its :attr:`key` is the run directory relative to the root.

    Attributes:
        algo: one of :data:`sb3_hcmix.algorithms.ALGOS`.
        config: the full environment configuration (``AeBSConfig.to_dict()``).
        hyperparams: the preset given to :func:`sb3_hcmix.algorithms.build_model` (constructor keywords).
        hyperparams_source: where it came from (``"default"``, ``"paper"``, ``"tuned"``, a file name).
        timesteps: environment steps of training.
        seed: training seed.
        eval: evaluation settings.
    """

    algo: str
    config: dict[str, Any]
    hyperparams: dict[str, Any]
    hyperparams_source: str
    timesteps: int
    seed: int
    eval: EvalSettings = EvalSettings()

    kind = "train"

    @property
    def setting(self) -> str:
        return setting_slug(self.config)

    @property
    def key(self) -> str:
        """``runs/<setting>/<algo>-<hash>/seed<S>``; the hash covers hyperparameters, budget and evaluation.

        The hyperparameters are hashed as earlier versions spelled them (:func:`sb3_hcmix.presets.legacy_spelling`),
        so that a run written before the preset format changed keeps its directory and is not redone.
        """
        h = content_hash([legacy_spelling(self.hyperparams), self.timesteps, dataclasses.asdict(self.eval),
                          FORMAT_VERSION])
        return f"runs/{self.setting}/{self.algo}-{h}/seed{self.seed}"

    def aebs_config(self) -> AeBSConfig:
        return AeBSConfig.from_dict(self.config)

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "algo": self.algo,
            "config": self.config,
            "hyperparams": self.hyperparams,
            "hyperparams_source": self.hyperparams_source,
            "timesteps": self.timesteps,
            "seed": self.seed,
            "eval": dataclasses.asdict(self.eval),
            "format_version": FORMAT_VERSION,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TrainSpec:
        return cls(
            algo=data["algo"],
            config=dict(data["config"]),
            hyperparams=normalize_preset(data["hyperparams"]),  # a spec.json of an earlier version: old spellings
            hyperparams_source=data.get("hyperparams_source", "?"),
            timesteps=int(data["timesteps"]),
            seed=int(data["seed"]),
            eval=EvalSettings(**data["eval"]),
        )


@dataclass(frozen=True)
class ReferenceSpec:
    """The reference layouts of one setting on the evaluation episodes of :attr:`eval`; one JSON file."""

    config: dict[str, Any]
    eval: EvalSettings
    references: ReferenceSettings = ReferenceSettings()

    kind = "reference"

    @property
    def setting(self) -> str:
        return setting_slug(self.config)

    @property
    def key(self) -> str:
        h = content_hash([self.eval.n_episodes, self.eval.seed, dataclasses.asdict(self.references), FORMAT_VERSION])
        return f"references/{self.setting}/{h}.json"

    def aebs_config(self) -> AeBSConfig:
        return AeBSConfig.from_dict(self.config)

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "config": self.config,
            "eval": dataclasses.asdict(self.eval),
            "references": dataclasses.asdict(self.references),
            "format_version": FORMAT_VERSION,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ReferenceSpec:
        return cls(
            config=dict(data["config"]),
            eval=EvalSettings(**data["eval"]),
            references=ReferenceSettings(**data["references"]),
        )


Job = TrainSpec | ReferenceSpec


def job_from_dict(data: Mapping[str, Any]) -> Job:
    """Inverse of ``job.to_dict()`` for both kinds."""
    return TrainSpec.from_dict(data) if data["kind"] == "train" else ReferenceSpec.from_dict(data)


# ============================================================================================== done / load
def is_done(path: str | os.PathLike[str]) -> bool:
    """Whether the run directory (or reference file) at ``path`` is finished and readable."""
    path = Path(path)
    try:
        if path.suffix == ".json":
            read_json(path)
            return True
        marker = read_json(path / DONE_FILE)
        return isinstance(marker, dict) and (path / "metrics.json").is_file()
    except (OSError, ValueError):
        return False


def load_result(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The metrics of a finished train run directory, or the content of a reference file."""
    path = Path(path)
    return read_json(path if path.suffix == ".json" else path / "metrics.json")


# ============================================================================================== training
def _make_curve_callback(
    config: AeBSConfig,
    eval_settings: EvalSettings,
    per_env_step: int,
    timesteps: int,
    progress: Callable[[int], None] | None,
):
    """An SB3 callback that records the learning curve (deterministic deployment EE on fixed episodes)."""
    from stable_baselines3.common.callbacks import BaseCallback

    from sb3_hcmix.evaluation import evaluate_deployment_policy

    class LearningCurveCallback(BaseCallback):
        """Every ``curve_every`` env steps: deployment and episode EE on ``curve_episodes`` fixed episodes."""

        def __init__(self) -> None:
            super().__init__(verbose=0)
            self.points: list[dict[str, float]] = []
            self.eval_wall_s = 0.0
            self.eval_cpu_s = 0.0
            self._next = eval_settings.curve_every if eval_settings.curve_every > 0 else math.inf
            self._last_reported = 0

        def env_steps(self) -> int:
            return self.num_timesteps // per_env_step

        def record(self) -> None:
            t0, c0 = time.perf_counter(), time.process_time()
            res = evaluate_deployment_policy(
                self.model, config, n_episodes=eval_settings.curve_episodes, seed=eval_settings.seed
            )
            self.eval_wall_s += time.perf_counter() - t0
            self.eval_cpu_s += time.process_time() - c0
            self.points.append(
                {
                    "env_steps": self.env_steps(),
                    "deployment_ee_mbit_per_j": res.mean("deployment_ee_mbit_per_j"),
                    "episode_ee_mbit_per_j": res.mean("episode_ee_mbit_per_j"),
                }
            )

        def _on_training_start(self) -> None:
            self.record()  # the untrained policy: where every curve starts

        def _on_step(self) -> bool:
            steps = self.env_steps()
            if progress is not None and steps > self._last_reported:
                progress(steps - self._last_reported)
                self._last_reported = steps
            if steps >= self._next and steps < timesteps:
                self._next += eval_settings.curve_every
                self.record()
            return True

    return LearningCurveCallback()


def _evaluation_payload(result: Any) -> dict[str, Any]:
    """The JSON part of an :class:`~sb3_hcmix.evaluation.EvaluationResult` kept in metrics.json.

    The UE positions are dropped: they follow from ``config.ue_seed`` (and would dominate the file's size).
    """
    data = result.to_dict()
    data.pop("ue_xy", None)
    data.pop("config", None)
    return data


def execute_train(
    spec: TrainSpec,
    run_dir: str | os.PathLike[str],
    *,
    progress: bool | None = False,
    on_progress: Callable[[int], None] | None = None,
    force: bool = False,
    device: str = "cpu",
    tensorboard_log: str | None = None,
    verbose: int = 0,
    checkpoint_every: int = 0,
) -> dict[str, Any]:
    """Train, evaluate and save one run into ``run_dir`` atomically; return its metrics.

    If ``run_dir`` is already finished, nothing is done and its metrics are returned (``metrics["skipped"]``).

    Args:
        spec: the run.
        run_dir: the final run directory.
        progress: show a tqdm bar over the environment steps (None: only on a terminal).
        on_progress: called with the number of new environment steps as training advances (for outer bars).
        force: retrain even if ``run_dir`` is finished; the old run is replaced only once the new one is complete.
        device: torch device of the model (``"cpu"``, ``"cuda"``, ``"auto"``).
        tensorboard_log: SB3's TensorBoard log directory (``None``: none).
        verbose: SB3's verbosity (0, 1, 2).
        checkpoint_every: every this many environment steps, SB3's ``CheckpointCallback`` saves the model and its
            replay buffer into ``<run_dir>/checkpoints/`` (0: none). They are built in the temp directory with the
            run and published with it; after an interrupt they are kept in ``run_dir`` (an unfinished run, redone
            and replaced by the next command), unless something is at ``run_dir`` already (a finished run is never
            replaced by an unfinished one).
    """
    from sb3_hcmix.algorithms import build_model, sb3_budget, steps_per_env_step
    from sb3_hcmix.evaluation import aebs_info_logger, evaluate_deployment_policy
    from sb3_hcmix.utils import set_torch_threads

    final = Path(os.path.abspath(run_dir))  # "." has no name to build a sibling temp directory from
    if is_done(final) and not force:
        metrics = load_result(final)
        metrics["skipped"] = True
        return metrics
    check_replaceable_run(final)  # before training: a folder that is not ours is refused, not lost
    final.parent.mkdir(parents=True, exist_ok=True)
    cleanup_stale_tmp(final.parent)
    set_torch_threads(None)  # 1 unless SB3_HCMIX_TORCH_THREADS says otherwise (10x faster on 2 cores)

    cfg = spec.aebs_config()
    total_timesteps, sb3_hp = sb3_budget(spec.algo, cfg, spec.timesteps, spec.hyperparams)
    tmp = _tmp_name(final)
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    bar = None
    try:
        write_json_atomic(tmp / RUN_MARKER, {"written_by": "sb3-hcmix", "key": spec.key})
        write_json_atomic(tmp / "spec.json", spec.to_dict())
        write_json_atomic(tmp / "config.json", spec.config)
        write_json_atomic(tmp / "hyperparams.json", {"source": spec.hyperparams_source, "hyperparams": spec.hyperparams,
                                                      "sb3_kwargs": sb3_hp, "sb3_total_timesteps": total_timesteps})
        if progress is not False:
            from tqdm.auto import tqdm

            # disable=None: automatic, i.e. shown on a terminal, silent in logs and pipes
            bar = tqdm(total=spec.timesteps, desc=f"{spec.algo} seed {spec.seed}", unit="step", leave=False,
                       dynamic_ncols=True, disable=None if progress is None else False)

        def advance(n: int) -> None:
            if bar is not None:
                bar.update(n)
            if on_progress is not None:
                on_progress(n)

        t_start, cpu_start = time.perf_counter(), time.process_time()
        model = build_model(spec.algo, cfg, sb3_hp, seed=spec.seed, device=device, tensorboard_log=tensorboard_log,
                            verbose=verbose)
        callback = _make_curve_callback(cfg, spec.eval, steps_per_env_step(spec.algo, cfg), spec.timesteps, advance)
        callbacks: list[Any] = [callback, aebs_info_logger()]  # + the env's metrics in the logs
        if checkpoint_every > 0:
            from stable_baselines3.common.callbacks import CheckpointCallback

            # one callback call per environment step (n_envs = 1; IDDPG steps all its agent slots at once)
            callbacks.append(CheckpointCallback(save_freq=int(checkpoint_every), save_path=str(tmp / CHECKPOINT_DIR),
                                                name_prefix="model", save_replay_buffer=True, verbose=verbose))
        t_learn, cpu_learn = time.perf_counter(), time.process_time()
        model.learn(total_timesteps, callback=callbacks, tb_log_name=f"{spec.algo}-seed{spec.seed}")
        learn_wall_s = time.perf_counter() - t_learn
        # CPU time as well: on a loaded machine it still says what the run costs on an idle core (1 torch thread)
        learn_cpu_s = time.process_time() - cpu_learn
        # SB3's save writes the zip in place; save under a temp name and rename so model.zip is never partial
        model.save(tmp / "model.tmp.zip")
        os.replace(tmp / "model.tmp.zip", tmp / "model.zip")

        t_eval = time.perf_counter()
        result = evaluate_deployment_policy(model, cfg, n_episodes=spec.eval.n_episodes, seed=spec.eval.seed)
        eval_wall_s = time.perf_counter() - t_eval
        callback.points.append(
            {
                "env_steps": spec.timesteps,
                "deployment_ee_mbit_per_j": float(np.mean(result.deployment_ee_mbit_per_j[: spec.eval.curve_episodes])),
                "episode_ee_mbit_per_j": float(np.mean(result.episode_ee_mbit_per_j[: spec.eval.curve_episodes])),
            }
        )
        metrics = {
            "key": spec.key,
            "algo": spec.algo,
            "seed": spec.seed,
            "setting": spec.setting,
            "timesteps": spec.timesteps,
            "config": spec.config,
            # training time excludes the learning-curve evaluations, so algorithms compare on learning cost
            "train_wall_s": learn_wall_s - callback.eval_wall_s,
            "curve_eval_wall_s": callback.eval_wall_s,
            "eval_wall_s": eval_wall_s,
            "total_wall_s": time.perf_counter() - t_start,
            "train_cpu_s": learn_cpu_s - callback.eval_cpu_s,
            "total_cpu_s": time.process_time() - cpu_start,
            "learning_curve": callback.points,
            "evaluation": _evaluation_payload(result),
            "host": _hostname(),
            "python": platform.python_version(),
        }
        write_json_atomic(tmp / "metrics.json", metrics)
        write_json_atomic(tmp / DONE_FILE, {"key": spec.key, "finished_unix": time.time(), "host": _hostname(),
                                            "pid": os.getpid()})
        _publish(tmp, final, replace_done=force)
        return metrics
    except BaseException:
        _keep_checkpoints(tmp, final)
        raise
    finally:
        if bar is not None:
            bar.close()
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def _keep_checkpoints(tmp: Path, final: Path) -> None:
    """After a failed or interrupted run: publish its checkpoints as an unfinished run (marker, spec, checkpoints).

    Only where nothing is at ``final`` yet (a finished run, or anything else, is never replaced by an unfinished
    one); the next command redoes the run, and its directory replaces this one.
    """
    ckpt = tmp / CHECKPOINT_DIR
    if not ckpt.is_dir() or not any(ckpt.iterdir()) or os.path.lexists(final):
        return
    with contextlib.suppress(OSError):
        for entry in tmp.iterdir():
            if entry.name not in (RUN_MARKER, "spec.json", "config.json", "hyperparams.json", CHECKPOINT_DIR):
                shutil.rmtree(entry) if entry.is_dir() else entry.unlink()
        os.rename(tmp, final)  # fails (and the temp directory is removed) if something appeared at final meanwhile


def _publish(tmp: Path, final: Path, replace_done: bool = False) -> None:
    """Move the complete ``tmp`` directory to ``final`` (one rename), replacing an unfinished ``final``.

    If another worker finished the same run meanwhile (a finished ``final`` appeared), its result is kept and ours
    dropped: both are complete, and keeping the first avoids ever deleting a finished run -- unless
    ``replace_done`` (``train --force``) asks for the new one. Only a run directory of ours is ever replaced
    (:func:`check_replaceable_run`).
    """
    for _ in range(3):
        if is_done(final) and not replace_done:
            return
        if os.path.lexists(final):
            check_replaceable_run(final)
            # unfinished leftover: move it aside first (rename is atomic; rmtree of the aside copy is not)
            aside = final.with_name(f".{final.name}.stale-{_hostname()}-{os.getpid()}-{uuid.uuid4().hex[:6]}")
            with contextlib.suppress(FileNotFoundError):
                os.replace(final, aside)
            shutil.rmtree(aside, ignore_errors=True)
        try:
            os.replace(tmp, final)
            return
        except OSError:
            continue  # someone else published (or left something) in between: look again
    raise OSError(f"could not move the finished run {tmp} to {final}")


# ============================================================================================== references
def execute_reference(spec: ReferenceSpec, path: str | os.PathLike[str], *,
                      progress: bool | None = False) -> dict[str, Any]:
    """Compute the reference layouts of ``spec`` and write them to ``path`` atomically (skipped if present).

    Episodes are computed one at a time so that a progress bar can follow the slow optimizer.
    """
    from sb3_hcmix.evaluation import reference_scores

    path = Path(path)
    if is_done(path):
        data = load_result(path)
        data["skipped"] = True
        return data
    path.parent.mkdir(parents=True, exist_ok=True)
    cleanup_stale_tmp(path.parent)
    t0 = time.perf_counter()
    cfg = spec.aebs_config()
    seeds = range(spec.eval.seed, spec.eval.seed + spec.eval.n_episodes)
    if progress is not False:
        from tqdm.auto import tqdm

        seeds = tqdm(seeds, desc="references", unit="episode", leave=False, disable=None if progress is None else False)
    parts = [
        references_payload(reference_scores(
            cfg, seed=s, n_episodes=1,
            n_random_layouts=spec.references.n_random_layouts,
            optimizer_budget=spec.references.optimizer_budget,
            optimizer_time_limit_s=spec.references.optimizer_time_limit_s,
        ))
        for s in seeds
    ]
    data = {k: (sum((p[k] for p in parts), []) if isinstance(parts[0][k], list) else parts[0][k]) for k in parts[0]}
    data.update(key=spec.key, setting=spec.setting, spec=spec.to_dict(), wall_s=time.perf_counter() - t0)
    write_json_atomic(path, data)
    return data


def optimizer_safety_net_note(reference_results: Iterable[Mapping[str, Any]]) -> str | None:
    """A warning if the optimizer's wall-clock safety net stopped it in any episode of these reference results
    (its EE then depends on machine load, not only on the seed); ``None`` if it never did."""
    hit = total = 0
    for data in reference_results:
        flags = data.get("optimizer_timed_out") or []
        hit += sum(bool(f) for f in flags)
        total += len(flags)
    if not hit:
        return None
    return (f"warning: the optimizer's wall-clock safety net stopped it in {hit} of {total} episode(s): those "
            "optimized EEs depend on machine load; rerun on a quieter machine or with a longer time limit")


def references_payload(refs: Any) -> dict[str, Any]:
    """JSON form of a :class:`~sb3_hcmix.evaluation.ReferenceScores` (per-episode fields are lists)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(refs):
        if f.name == "config":
            continue
        out[f.name] = to_jsonable(getattr(refs, f.name))
    return out


# ============================================================================================== dispatch
def execute_job(job: Job, root: str | os.PathLike[str], *, progress: bool | None = False,
                on_progress: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Run one job (train run or reference file) under ``root``; finished jobs are skipped."""
    path = Path(root) / job.key
    if isinstance(job, TrainSpec):
        return execute_train(job, path, progress=progress, on_progress=on_progress)
    return execute_reference(job, path, progress=progress)


def job_cost(job: Job) -> int:
    """A rough relative cost (for scheduling the longest jobs first and for progress bars)."""
    if isinstance(job, TrainSpec):
        return int(job.timesteps)
    return 1
