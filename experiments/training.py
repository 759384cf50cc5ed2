"""A train run: train one (algorithm, setting, seed), evaluate it (docs/MODEL.md §9) and publish its directory.

A run lives in ``<root>/<key>/`` with ``spec.json`` (everything that defines it), ``config.json`` and
``hyperparams.json`` (two parts of it, for convenience), ``model.zip`` (the trained SB3 model,
``experiments.algorithms.load_model`` reloads it), ``metrics.json`` (the learning curve, the final evaluation per
episode, the wall and CPU times) and ``done.json``, written last; it is built in a temp directory and published in
one rename (:mod:`experiments.rundir`).

Timesteps are *environment steps* for every algorithm. IDDPG's SB3 model counts one timestep per agent slot
(``n_aebs`` per environment step, see :mod:`sb3_hcmix.iddpg`), so its budget, ``learning_starts`` and
``buffer_size`` are multiplied by ``n_aebs``: every algorithm sees the same number of environment steps, the same
warm-up and a replay memory spanning the same number of environment steps (one gradient step per env step).
"""

from __future__ import annotations

import contextlib
import math
import os
import platform
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from env import AeBSConfig
from env.evaluation import AEBS_EPISODE_MEAN_INFO_KEYS, AEBS_FINAL_INFO_KEYS
from experiments.rundir import (
    CHECKPOINT_DIR,
    DONE_FILE,
    RUN_MARKER,
    check_replaceable_run,
    cleanup_stale_tmp,
    evaluation_payload,
    host_name,
    is_done,
    load_result,
    publish_run,
    tmp_name,
    write_json_atomic,
)
from experiments.specs import EvalSettings, TrainSpec
from sb3_hcmix.callbacks import EpisodeInfoLogger
from sb3_hcmix.serialization import atomic_path


class LearningCurveCallback(BaseCallback):
    """Every ``curve_every`` env steps: deterministic deployment and episode EE on ``curve_episodes`` fixed episodes,
    with the training wall and CPU seconds spent to get there (the curve's evaluations not counted).

    Args:
        config: the environment.
        eval_settings: how often and on which episodes.
        per_env_step: SB3 timesteps per environment step (IDDPG: one per agent slot).
        timesteps: environment steps of the run (the final point is added from the final evaluation).
        progress: called with the number of new environment steps as training advances.
    """

    def __init__(self, config: AeBSConfig, eval_settings: EvalSettings, per_env_step: int, timesteps: int,
                 progress: Callable[[int], None] | None = None) -> None:
        super().__init__(verbose=0)
        self.config, self.eval_settings = config, eval_settings
        self.per_env_step, self.timesteps, self.progress = per_env_step, timesteps, progress
        self.points: list[dict[str, float]] = []
        self.eval_wall_s = 0.0
        self.eval_cpu_s = 0.0
        self._start_wall_s, self._start_cpu_s = time.perf_counter(), time.process_time()
        self._next = eval_settings.curve_every if eval_settings.curve_every > 0 else math.inf
        self._last_reported = 0

    def env_steps(self) -> int:
        return self.num_timesteps // self.per_env_step

    def record(self) -> None:
        from env.evaluation import evaluate_deployment_policy

        t0, c0 = time.perf_counter(), time.process_time()
        train_wall_s, train_cpu_s = self.train_times(t0, c0)
        res = evaluate_deployment_policy(self.model, self.config, n_episodes=self.eval_settings.curve_episodes,
                                         seed=self.eval_settings.seed)
        self.eval_wall_s += time.perf_counter() - t0
        self.eval_cpu_s += time.process_time() - c0
        self.points.append({"env_steps": self.env_steps(),
                            "deployment_ee_mbit_per_j": res.mean("deployment_ee_mbit_per_j"),
                            "episode_ee_mbit_per_j": res.mean("episode_ee_mbit_per_j"),
                            "train_wall_s": train_wall_s, "train_cpu_s": train_cpu_s})

    def train_times(self, wall_s: float, cpu_s: float) -> tuple[float, float]:
        """Training wall and CPU seconds from the start of learning to the clock readings ``wall_s`` / ``cpu_s``,
        without the curve's own evaluations: what a point of the curve cost to reach."""
        return (wall_s - self._start_wall_s - self.eval_wall_s, cpu_s - self._start_cpu_s - self.eval_cpu_s)

    def _on_training_start(self) -> None:
        self._start_wall_s, self._start_cpu_s = time.perf_counter(), time.process_time()
        self.record()  # the untrained policy: where every curve starts

    def _on_step(self) -> bool:
        steps = self.env_steps()
        if self.progress is not None and steps > self._last_reported:
            self.progress(steps - self._last_reported)
            self._last_reported = steps
        if steps >= self._next and steps < self.timesteps:
            self._next += self.eval_settings.curve_every
            self.record()
        return True


@dataclass
class _Trained:
    """What :func:`_train` hands on: the model, its curve callback and the learning times."""

    model: Any
    curve: LearningCurveCallback
    learn_wall_s: float
    learn_cpu_s: float
    #: the same without the curve's evaluations, from the callback's clock (the last point of the curve)
    train_wall_s: float
    train_cpu_s: float


def _write_spec_files(tmp: Path, spec: TrainSpec, sb3_hp: dict[str, Any], total_timesteps: int) -> None:
    """The run marker first (the directory is ours), then what defines the run."""
    write_json_atomic(tmp / RUN_MARKER, {"written_by": "sb3-hcmix", "key": spec.key})
    write_json_atomic(tmp / "spec.json", spec.to_dict())
    write_json_atomic(tmp / "config.json", spec.config)
    write_json_atomic(tmp / "hyperparams.json", {"source": spec.hyperparams_source, "hyperparams": spec.hyperparams,
                                                  "sb3_kwargs": sb3_hp, "sb3_total_timesteps": total_timesteps})


def aebs_info_logger(stats_window_size: int = 100) -> EpisodeInfoLogger:
    """The training callback of the AeBS experiments: :class:`sb3_hcmix.callbacks.EpisodeInfoLogger` with the env's
    :data:`~env.evaluation.AEBS_EPISODE_MEAN_INFO_KEYS` and :data:`~env.evaluation.AEBS_FINAL_INFO_KEYS`.

    :param stats_window_size: Number of last episodes averaged in each logged value.
    :return: The callback, e.g. ``model.learn(n, callback=aebs_info_logger())``.
    """
    return EpisodeInfoLogger(AEBS_EPISODE_MEAN_INFO_KEYS, AEBS_FINAL_INFO_KEYS, stats_window_size=stats_window_size)


def _train(spec: TrainSpec, cfg: AeBSConfig, sb3_hp: dict[str, Any], total_timesteps: int, tmp: Path,
           advance: Callable[[int], None], *, device: str, tensorboard_log: str | None, verbose: int,
           checkpoint_every: int) -> _Trained:
    """Build and train the model; save it as ``tmp/model.zip`` (never partial: saved under a temp name, renamed)."""
    from experiments.algorithms import build_model, steps_per_env_step

    model = build_model(spec.algo, cfg, sb3_hp, seed=spec.seed, device=device, tensorboard_log=tensorboard_log,
                        verbose=verbose, n_envs=spec.n_envs)
    curve = LearningCurveCallback(cfg, spec.eval, steps_per_env_step(spec.algo, cfg), spec.timesteps, advance)
    callbacks: list[Any] = [curve, aebs_info_logger()]  # + the env's metrics in the logs
    if checkpoint_every > 0:
        from stable_baselines3.common.callbacks import CheckpointCallback

        # one callback call per vector step: n_envs environment steps (IDDPG steps all its agent slots at once)
        callbacks.append(CheckpointCallback(save_freq=max(1, int(checkpoint_every) // spec.n_envs),
                                            save_path=str(tmp / CHECKPOINT_DIR),
                                            name_prefix="model", save_replay_buffer=True, verbose=verbose))
    t_learn, cpu_learn = time.perf_counter(), time.process_time()
    model.learn(total_timesteps, callback=callbacks, tb_log_name=f"{spec.algo}-seed{spec.seed}")
    # CPU time as well: on a loaded machine it still says what the run costs on an idle core (1 torch thread)
    t_end, cpu_end = time.perf_counter(), time.process_time()
    trained = _Trained(model, curve, t_end - t_learn, cpu_end - cpu_learn, *curve.train_times(t_end, cpu_end))
    with atomic_path(tmp / "model.zip") as path:  # SB3's save writes the zip in place
        model.save(path)
    return trained


def _evaluate(spec: TrainSpec, cfg: AeBSConfig, trained: _Trained, t_start: float, cpu_start: float) -> dict[str, Any]:
    """The final evaluation (the learning curve's last point comes from it) and the run's metrics."""
    from env.evaluation import evaluate_deployment_policy

    t_eval = time.perf_counter()
    result = evaluate_deployment_policy(trained.model, cfg, n_episodes=spec.eval.n_episodes, seed=spec.eval.seed)
    eval_wall_s = time.perf_counter() - t_eval
    curve, k = trained.curve, spec.eval.curve_episodes
    curve.points.append({"env_steps": spec.timesteps,
                         "deployment_ee_mbit_per_j": float(np.mean(result.deployment_ee_mbit_per_j[:k])),
                         "episode_ee_mbit_per_j": float(np.mean(result.episode_ee_mbit_per_j[:k])),
                         "train_wall_s": trained.train_wall_s, "train_cpu_s": trained.train_cpu_s})
    return {
        "key": spec.key, "algo": spec.algo, "seed": spec.seed, "setting": spec.setting, "timesteps": spec.timesteps,
        "config": spec.config,
        # training time excludes the learning-curve evaluations, so algorithms compare on learning cost
        "train_wall_s": trained.learn_wall_s - curve.eval_wall_s,
        "curve_eval_wall_s": curve.eval_wall_s,
        "eval_wall_s": eval_wall_s,
        "total_wall_s": time.perf_counter() - t_start,
        "train_cpu_s": trained.learn_cpu_s - curve.eval_cpu_s,
        "total_cpu_s": time.process_time() - cpu_start,
        "learning_curve": curve.points,
        "evaluation": evaluation_payload(result),
        "host": host_name(),
        "python": platform.python_version(),
    }


def _step_bar(spec: TrainSpec, progress: bool | None) -> Any:
    """A tqdm bar over the environment steps, or None (``progress=None``: shown on a terminal only)."""
    if progress is False:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=spec.timesteps, desc=f"{spec.algo} seed {spec.seed}", unit="step", leave=False,
                dynamic_ncols=True, disable=None if progress is None else False)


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
    from experiments.algorithms import to_sb3_units
    from sb3_hcmix.utils import set_torch_threads

    final = Path(os.path.abspath(run_dir))  # "." has no name to build a sibling temp directory from
    if is_done(final) and not force:
        return {**load_result(final), "skipped": True}
    check_replaceable_run(final)  # before training: a folder that is not ours is refused, not lost
    final.parent.mkdir(parents=True, exist_ok=True)
    cleanup_stale_tmp(final.parent)
    set_torch_threads(None)  # 1 unless SB3_HCMIX_TORCH_THREADS says otherwise (10x faster on 2 cores)
    cfg = spec.aebs_config()
    total_timesteps, sb3_hp = to_sb3_units(spec.algo, cfg, spec.timesteps, spec.hyperparams)
    tmp = tmp_name(final)
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    bar = None
    try:
        _write_spec_files(tmp, spec, sb3_hp, total_timesteps)
        bar = _step_bar(spec, progress)

        def advance(n: int) -> None:
            if bar is not None:
                bar.update(n)
            if on_progress is not None:
                on_progress(n)

        t_start, cpu_start = time.perf_counter(), time.process_time()
        trained = _train(spec, cfg, sb3_hp, total_timesteps, tmp, advance, device=device,
                         tensorboard_log=tensorboard_log, verbose=verbose, checkpoint_every=checkpoint_every)
        metrics = _evaluate(spec, cfg, trained, t_start, cpu_start)
        write_json_atomic(tmp / "metrics.json", metrics)
        write_json_atomic(tmp / DONE_FILE, {"key": spec.key, "finished_unix": time.time(), "host": host_name(),
                                            "pid": os.getpid()})
        publish_run(tmp, final, replace_done=force)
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
