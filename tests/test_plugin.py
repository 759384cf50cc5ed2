"""sb3_hcmix as a general SB3 plugin: the JointLayout contract, the env-agnostic episode-info callback, a core that
never imports the AeBS package (``import sb3_hcmix`` next to a user's own ``env.py``), global torch state untouched."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import DDPG
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_hcmix import VDNDDPG, EpisodeInfoLogger, JointLayout
from sb3_hcmix.layout import as_joint_layout

REPO = Path(__file__).resolve().parents[1]
SIZES = {"n_agents": 2, "agent_obs_dim": 3, "agent_action_dim": 1, "state_dim": 4}


class TwoAgentEnv(gym.Env):
    """Two agents, observation [o_0 (3), o_1 (3), s (4)], action [a_0, a_1]; ``info`` has a per-step ``x`` = step
    number and ``y`` = 10 * step; episodes of ``length`` steps. ``layout``: the ``joint_layout`` attribute (None: none).
    """

    observation_space = spaces.Box(-1.0, 1.0, (10,), np.float32)
    action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)

    def __init__(self, layout=SIZES, length: int = 4) -> None:
        if layout is not None:
            self.joint_layout = layout
        self.length = length
        self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(10, np.float32), {}

    def step(self, action):
        self.t += 1
        return np.zeros(10, np.float32), 0.0, False, self.t >= self.length, {"x": float(self.t), "y": 10.0 * self.t}


# ---------------------------------------------------------------------------------------------- JointLayout
def test_layout_from_a_mapping_and_its_errors() -> None:
    layout = as_joint_layout(SIZES)
    assert layout == JointLayout(2, 3, 1, 4) and layout.obs_dim == 10 and layout.action_dim == 2
    assert JointLayout.from_dict(layout.to_dict()) == layout and as_joint_layout(layout) is layout
    with pytest.raises(ValueError, match=r"missing \['state_dim'\], unknown \['extra'\]"):
        as_joint_layout({**{k: v for k, v in SIZES.items() if k != "state_dim"}, "extra": 1})
    with pytest.raises(ValueError, match="joint_layout: agent_obs_dim must be a positive int, got 0"):
        as_joint_layout({**SIZES, "agent_obs_dim": 0})
    with pytest.raises(TypeError, match="must be a sb3_hcmix.JointLayout or a mapping"):
        as_joint_layout([2, 3, 1, 4])


def test_env_layout_as_a_mapping_and_policy_kwargs_layout_for_an_env_without_one() -> None:
    model = VDNDDPG("MlpPolicy", TwoAgentEnv(), learning_starts=10, seed=0)
    assert model.joint_layout == JointLayout(**SIZES)
    # an env without the attribute: the layout may come from policy_kwargs
    model = VDNDDPG("MlpPolicy", TwoAgentEnv(layout=None), policy_kwargs={"joint_layout": SIZES}, seed=0)
    assert model.joint_layout == JointLayout(**SIZES)
    with pytest.raises(ValueError, match="differs from policy_kwargs"):
        VDNDDPG("MlpPolicy", TwoAgentEnv(), policy_kwargs={"joint_layout": {**SIZES, "state_dim": 5}})
    with pytest.raises(TypeError, match="env.joint_layout must be a sb3_hcmix.JointLayout or a mapping"):
        VDNDDPG("MlpPolicy", TwoAgentEnv(layout=(2, 3, 1, 4)))


# ---------------------------------------------------------------------------------------------- EpisodeInfoLogger
def test_episode_info_logger_means_and_final_values_over_envs(tmp_path) -> None:
    """Two envs with episodes of 2 and 4 steps: x means 1.5 and 2.5, final x 2 and 4 (any SB3 algorithm)."""
    venv = DummyVecEnv([lambda: TwoAgentEnv(length=2), lambda: TwoAgentEnv(length=4)])
    model = DDPG("MlpPolicy", venv, learning_starts=100, seed=0)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    logger = EpisodeInfoLogger(mean_keys=("x", "missing"), final_keys=("y",), stats_window_size=100)
    model.learn(8, log_interval=1, callback=logger)  # 4 vec steps: env 0 ends 2 episodes, env 1 one
    assert list(logger.buffers["x"]) == [1.5, 1.5, 2.5]
    assert list(logger.buffers["final_y"]) == [20.0, 20.0, 40.0]
    assert len(logger.buffers["missing"]) == 0
    with open(tmp_path / "progress.csv") as fh:
        rows = list(csv.DictReader(fh))
    logged = [r for r in rows if r["rollout/x"]]  # SB3 dumps once per env ending an episode: the first row has them
    assert [float(r["rollout/x"]) for r in logged] == pytest.approx([1.5, 11 / 6])
    assert [float(r["rollout/final_y"]) for r in logged] == pytest.approx([20.0, 80 / 3])
    assert "rollout/missing" not in rows[-1]


def test_episode_info_logger_bad_arguments() -> None:
    with pytest.raises(TypeError, match="mean_keys must be a sequence of info keys, not one string"):
        EpisodeInfoLogger(mean_keys="x")
    with pytest.raises(TypeError, match="final_keys must hold non-empty strings"):
        EpisodeInfoLogger(final_keys=("", 3))
    with pytest.raises(ValueError, match="stats_window_size must be a positive int, got 0"):
        EpisodeInfoLogger(stats_window_size=0)


# ---------------------------------------------------------------------------------------------- global state
def test_building_and_training_a_model_leaves_torch_threads_alone() -> None:
    th.set_num_threads(2)
    try:
        VDNDDPG("MlpPolicy", TwoAgentEnv(), learning_starts=5, batch_size=4, seed=0).learn(10)
        assert th.get_num_threads() == 2
    finally:
        th.set_num_threads(1)


# ---------------------------------------------------------------------------------------------- layering
def _run(code: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=cwd, capture_output=True, text=True,
                          timeout=300, env=env)


def test_plugin_core_never_imports_the_aebs_package(tmp_path) -> None:
    """With a user's own env.py in the working directory (first on sys.path), the plugin still imports and trains."""
    (tmp_path / "env.py").write_text("raise ImportError('the user env.py was imported')\n")
    code = """
        import sys
        import numpy as np
        import torch
        torch.set_num_threads(1)
        import sb3_hcmix, sb3_hcmix.wrappers, sb3_hcmix.callbacks, sb3_hcmix.layout, sb3_hcmix.mixers
        from sb3_hcmix import HCMIXDDPG
        assert "env" not in sys.modules, "the plugin core imported a module named env"
        try:
            from mpe2 import simple_spread_v4
        except ImportError:
            print("NO-MPE2")
            raise SystemExit(0)
        from sb3_hcmix.wrappers import ParallelJointEnv
        env = ParallelJointEnv(simple_spread_v4.parallel_env(continuous_actions=True, max_cycles=25))
        model = HCMIXDDPG("MlpPolicy", env, learning_starts=100, batch_size=16, seed=0,
                          policy_kwargs=dict(net_arch=[16])).learn(200)
        assert "env" not in sys.modules and model.num_timesteps == 200
        print("OK", sb3_hcmix.__file__)
    """
    result = _run(code, tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    if "NO-MPE2" in result.stdout:
        pytest.skip("mpe2 is not installed (a test extra, Python >= 3.11)")
    assert result.stdout.startswith("OK") and str(REPO) in result.stdout


# ---------------------------------------------------------------------------------------------- packaging
def test_gymnasium_make_with_the_module_prefix_in_a_fresh_interpreter(tmp_path) -> None:
    """Gymnasium >= 1.0 loads no entry points: "env:MultiAeBS-v0" imports env, which registers the id."""
    code = """
        import gymnasium as gym
        env = gym.make("env:MultiAeBS-v0", n_aebs=3, n_ues=20)
        obs, _ = env.reset(seed=0)
        print(type(env.unwrapped).__name__, env.unwrapped.config.n_aebs, obs.shape == env.observation_space.shape,
              gym.make("MultiAeBS-v0").unwrapped.config.n_aebs)
    """
    result = _run(code, tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    assert result.stdout.split() == ["MultiAeBSJointEnv", "3", "True", "10"]


def test_a_missing_optional_extra_is_a_one_line_install_hint(tmp_path) -> None:
    """Without matplotlib (the [experiments] extra) `sb3-hcmix compare` says what to install, exit status 2."""
    code = f"""
        import importlib.abc, sys

        class NoMatplotlib(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] == "matplotlib":
                    raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)
                return None

        sys.meta_path.insert(0, NoMatplotlib())
        from experiments.cli import main
        sys.exit(main(["compare", "--budget", "quick", "--out", {str(tmp_path / "out")!r}]))
    """
    result = _run(code, tmp_path)
    assert result.returncode == 2, result.stderr[-3000:]
    assert result.stderr.strip().splitlines()[-1] == (
        "sb3-hcmix compare: needs the optional package 'matplotlib', which is not installed: "
        "pip install 'sb3-hcmix[experiments]'"
    )


def test_the_wheel_works_alone(tmp_path) -> None:
    """A wheel built from the repository, unpacked alone on sys.path beside the dependencies (``python -S``: no
    ``.pth`` file, so not this checkout's editable install): ``sb3-hcmix --help``, the plugin and the env import from
    the wheel, which ships the LICENSE, py.typed and the console script."""
    import importlib.metadata
    import importlib.util
    import shutil
    import site
    import zipfile

    # built from a copy: setuptools writes build/ and *.egg-info into the source tree
    source = tmp_path / "source"
    shutil.copytree(REPO, source, ignore=shutil.ignore_patterns(
        ".git", "build", "dist", "runs", "results", "*.egg-info", ".venv*", "__pycache__", ".*_cache", ".hypothesis"))
    cmd = [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path / "dist"), str(source)]
    setuptools_ok = importlib.util.find_spec("setuptools") is not None and int(
        importlib.metadata.version("setuptools").split(".")[0]) >= 77
    if setuptools_ok:
        cmd.insert(4, "--no-build-isolation")  # fast and offline when the build backend is already here
    build = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert build.returncode == 0, build.stderr[-3000:]
    (wheel,) = (tmp_path / "dist").glob("sb3_hcmix-*.whl")
    with zipfile.ZipFile(wheel) as zf:
        names = set(zf.namelist())
        zf.extractall(tmp_path / "wheel")
        metadata = next(zf.read(n).decode() for n in names if n.endswith(".dist-info/METADATA"))
        entry_points = next(zf.read(n).decode() for n in names if n.endswith(".dist-info/entry_points.txt"))
    assert "sb3_hcmix/py.typed" in names and any(n.endswith("licenses/LICENSE") for n in names)
    assert "License-Expression: MIT" in metadata and "Requires-Dist: stable-baselines3<2.10,>=2.9" in metadata
    assert not any(line.startswith("Requires-Dist: optuna") and "extra" not in line for line in metadata.splitlines())
    assert "sb3-hcmix = experiments.cli:main" in entry_points and "gymnasium.envs" not in entry_points
    code = f"""
        import sys
        sys.path[:0] = [{str(tmp_path / "wheel")!r}]
        sys.path.extend({site.getsitepackages()!r})
        import sb3_hcmix, sb3_hcmix.wrappers, env
        assert sb3_hcmix.__file__.startswith({str(tmp_path / "wheel")!r}), sb3_hcmix.__file__
        assert env.__file__.startswith({str(tmp_path / "wheel")!r}), env.__file__
        from sb3_hcmix import VDNDDPG
        model = VDNDDPG("MlpPolicy", env.MultiAeBSJointEnv(env.AeBSConfig(n_aebs=3, n_ues=20)), seed=0)
        from experiments.cli import main
        main(["--help"])
    """
    result = subprocess.run([sys.executable, "-S", "-c", textwrap.dedent(code)], cwd=tmp_path, capture_output=True,
                            text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "usage: sb3-hcmix" in result.stdout and "compare" in result.stdout


def test_documents_cited_by_the_code_and_docs_are_in_the_repository() -> None:
    """Every ``docs/NAME.md`` that a source file, the README or a doc cites exists; nothing cites the steering
    repository's files (``shared/spec``) or the former ENV_SPEC name, which the wheel and a clone do not have."""
    cited, outside = set(), []
    paths = [*REPO.glob("*.md"), *REPO.glob("docs/*.md"), *REPO.glob("pyproject.toml")]
    for package in ("env", "sb3_hcmix", "tuning", "tests", "examples", "benchmarks"):
        paths.extend((REPO / package).rglob("*.py"))
    for path in paths:
        text = path.read_text(encoding="utf-8")
        for name in ("MODEL", "DESIGN", "ALGORITHMS", "RESULTS", "TUNING", "BENCHMARKS"):
            if f"docs/{name}.md" in text or (path.parent.name == "docs" and f"{name}.md" in text):
                cited.add(name)
        if path.name != "test_plugin.py" and ("ENV_" + "SPEC" in text or "shared/" + "spec" in text):
            outside.append(str(path.relative_to(REPO)))
    assert not outside, f"cite files outside the repository: {outside}"
    assert "MODEL" in cited
    missing = [name for name in sorted(cited) if not (REPO / "docs" / f"{name}.md").is_file()]
    assert not missing, missing
