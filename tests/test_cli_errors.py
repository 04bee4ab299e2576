"""What a new user of ``python -m sb3_ve.train`` sees when something is wrong: clear errors before training, no leftovers."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

pytest.importorskip("rl_zoo3")

import rl_zoo3.utils

from sb3_ve.train import main as train_main
from sb3_ve.zoo import HYPERPARAMS_DIR, YAML_NAMES, register_zoo
from sb3_ve.zoo_checks import (
    HyperparameterError,
    check_hyperparameters,
    check_replay_buffer_kwargs,
    removed_on_failure,
)

ENV = "sb3_ve/PointMaze-U-v0"
RUN_NAME = "sb3_ve-PointMaze-U-v0"
#: no goal evaluation, no progress bar: these runs are meant to fail before training
QUIET = ["--env", ENV, "-n", "200", "--goal-eval-freq", "0", "--no-progress-bar"]


def _train(capsys, logs: Path, *args: str) -> tuple[int | str | None, str]:
    """Run ``sb3_ve.train`` in-process; the exit code and stderr of a usage error."""
    with pytest.raises(SystemExit) as exit_info:
        train_main(["-f", str(logs), *QUIET, *args])
    return exit_info.value.code, capsys.readouterr().err


def _entry(**changes) -> dict:
    entry = dict(yaml.safe_load((HYPERPARAMS_DIR / "vesac.yml").read_text())[ENV])
    entry.update(changes)
    return {key: value for key, value in entry.items() if value is not None}


# ------------------------------------------------------------------------------------------- hyperparameter names
def test_typo_on_the_command_line_fails_before_any_folder_exists(tmp_path):
    """The new user's typo: exit code 2, the nearest name and its origin on stderr, no traceback, no run folder."""
    logs = tmp_path / "logs"
    process = subprocess.run(
        [sys.executable, "-m", "sb3_ve.train", "-f", str(logs), *QUIET, "--hyperparams", "imitaton_coef:0.2"],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert process.returncode == 2, process.stderr[-3000:]
    assert "unknown hyperparameter 'imitaton_coef' (from --hyperparams)" in process.stderr
    assert "did you mean 'imitation_coef'" in process.stderr  # (or 'imitation_kwargs')
    assert "Traceback" not in process.stderr
    assert not logs.exists()


def test_a_moved_vesac_argument_names_its_new_place_before_any_folder_exists(tmp_path, capsys):
    """sb3-ve 0.1's flat VESAC arguments (here pi^h's network) fail in the checks with the new spelling."""
    logs = tmp_path / "logs"
    code, err = _train(capsys, logs, "--hyperparams", "subgoal_net_arch:[32, 32]", "prior:'target'")
    assert code == 2
    assert "VESAC(subgoal_net_arch=...) was removed in sb3-ve 0.2: pass policy_kwargs=dict(subgoal_net_arch=[32, 32])" in err
    assert "VESAC(prior=...) was removed in sb3-ve 0.2" in err and "(from --hyperparams)" in err
    assert not logs.exists()


def test_typo_in_a_hyperparameter_file_names_the_file_and_entry(tmp_path, capsys):
    """A wrong key in a YAML entry: the file and the entry are named, with the close valid names."""
    conf = tmp_path / "mine.yml"
    conf.write_text(yaml.safe_dump({ENV: _entry(bach_size=64)}))
    logs = tmp_path / "logs"
    code, err = _train(capsys, logs, "--conf-file", str(conf))
    assert code == 2
    assert f"unknown hyperparameter 'bach_size' (from {conf}, its entry for {ENV})" in err
    assert "did you mean 'batch_size'" in err
    assert "Valid names: the arguments of sb3_ve.VESAC" in err and "n_timesteps" in err
    assert not logs.exists()


def test_every_wrong_name_is_reported_at_once(tmp_path, capsys):
    """Options given as hyperparameters name their option; a name with no close match says so; one line each."""
    logs = tmp_path / "logs"
    code, err = _train(capsys, logs, "--hyperparams", "seed:3", "zzzz:1", "device:'cpu'")
    assert code == 2
    assert "'seed' (from --hyperparams) is set by the command-line option --seed" in err
    assert "'device' (from --hyperparams) is set by the command-line option --device" in err
    assert "unknown hyperparameter 'zzzz' (from --hyperparams) for --algo vesac (sb3_ve.VESAC): no valid name is close." in err
    assert not logs.exists()


def test_entry_without_n_timesteps_or_policy(tmp_path, capsys):
    """RL Zoo's KeyError and the constructor's missing argument become one message each."""
    conf = tmp_path / "mine.yml"
    conf.write_text(yaml.safe_dump({ENV: _entry(n_timesteps=None, policy=None)}))
    code, err = _train(capsys, tmp_path / "logs", "--conf-file", str(conf))
    assert code == 2
    assert "lacks 'policy' (e.g. policy: MultiInputPolicy)" in err
    assert "lacks 'n_timesteps' (RL Zoo reads it even when -n is given)" in err


def test_replay_buffer_kwargs_are_checked_against_the_buffer(tmp_path, capsys):
    """A wrong buffer key is named with the buffer class and its nearest valid key."""
    logs = tmp_path / "logs"
    code, err = _train(capsys, logs, "--hyperparams", "replay_buffer_kwargs:dict(virtual_fractoin=0.4)")
    assert code == 2
    assert (
        "unknown replay_buffer_kwargs key 'virtual_fractoin' (from --hyperparams) for sb3_ve.VirtualExperienceReplayBuffer"
        in err
    )
    assert "did you mean 'virtual_fraction'" in err
    assert not logs.exists()


def test_sb3_algorithms_are_checked_too(tmp_path, capsys):
    """The check reads any algorithm's constructor: SAC (the baseline) gets the same help."""
    code, err = _train(capsys, tmp_path / "logs", "--algo", "sac", "--hyperparams", "learning_rat:0.001")
    assert code == 2
    assert "unknown hyperparameter 'learning_rat' (from --hyperparams) for --algo sac (stable_baselines3.SAC)" in err
    assert "did you mean 'learning_rate'" in err


@pytest.mark.parametrize("algo", ["vesac", "sac", "ris", "gcsl"])
def test_every_shipped_entry_passes_the_check(algo):
    """The check accepts every entry of sb3-ve's own hyperparameter files (and their buffer keys)."""
    register_zoo()
    entries = yaml.safe_load((HYPERPARAMS_DIR / f"{algo}.yml").read_text())
    for env_id, entry in entries.items():
        check_hyperparameters(algo, rl_zoo3.utils.ALGOS[algo], entry, lambda _, origin=env_id: origin)
        buffer_class = YAML_NAMES[entry.get("replay_buffer_class", "VirtualExperienceReplayBuffer")]
        check_replay_buffer_kwargs(buffer_class, entry.get("replay_buffer_kwargs", {}), env_id)


class _TakesKwargs:
    """An algorithm whose constructor rules on extra names itself (e.g. to explain removed ones)."""

    def __init__(self, policy: str, env: object, learning_rate: float = 1e-3, **kwargs: object):
        if "old_name" in kwargs:
            raise ValueError("old_name was removed in 0.2: use new_name")


def test_constructor_with_kwargs_gives_its_own_message(tmp_path, monkeypatch):
    """Names a **kwargs constructor does not list reach it, so its own message (a removed name) gets through."""
    monkeypatch.setitem(rl_zoo3.utils.ALGOS, "mine", _TakesKwargs)
    conf = tmp_path / "mine.yml"
    conf.write_text(yaml.safe_dump({ENV: {"policy": "MultiInputPolicy", "n_timesteps": 10, "old_name": 1}}))
    with pytest.raises(ValueError, match=r"old_name was removed in 0\.2: use new_name"):
        train_main(["-f", str(tmp_path / "logs"), *QUIET, "--algo", "mine", "--conf-file", str(conf)])
    assert not (tmp_path / "logs").exists()
    with pytest.raises(HyperparameterError, match="set by the command-line option --seed"):
        check_hyperparameters("mine", _TakesKwargs, {"policy": "MlpPolicy", "n_timesteps": 1, "seed": 0}, lambda _: "test")
    check_replay_buffer_kwargs(_TakesKwargs, {"anything": 1}, "test")  # a **kwargs buffer: no check


# ------------------------------------------------------------------------------------- no folder left on failure
def test_failed_set_up_removes_the_run_folder_it_created(tmp_path, capsys):
    """An env RL Zoo cannot build (after it made the run folder): the folder goes, earlier runs stay."""
    earlier = tmp_path / "logs" / "vesac" / f"{RUN_NAME}_1"
    earlier.mkdir(parents=True)
    (earlier / "keep.txt").write_text("an earlier run")
    bad_env = ["--env-kwargs", "not_an_env_argument:1"]
    with pytest.raises(TypeError, match="not_an_env_argument"):
        train_main(["-f", str(tmp_path / "logs"), *QUIET, *bad_env])
    assert f"removed the run folder {tmp_path / 'logs' / 'vesac' / RUN_NAME}_2" in capsys.readouterr().err
    assert sorted(p.name for p in (tmp_path / "logs" / "vesac").iterdir()) == [f"{RUN_NAME}_1"]
    assert (earlier / "keep.txt").read_text() == "an earlier run"

    with pytest.raises(TypeError, match="not_an_env_argument"):  # nothing existed: nothing stays
        train_main(["-f", str(tmp_path / "new"), *QUIET, *bad_env])
    assert not (tmp_path / "new").exists()


def test_removed_on_failure_keeps_what_existed(tmp_path):
    """Only folders the block created are removed; a parent that holds something else stays."""
    parent, run = tmp_path / "logs", tmp_path / "logs" / "algo" / "run_1"
    with pytest.raises(RuntimeError), removed_on_failure(run, parents=(parent, run.parent)):
        run.mkdir(parents=True)
        (run / "monitor.csv").write_text("")
        raise RuntimeError
    assert not parent.exists()
    (parent / "other").mkdir(parents=True)
    with pytest.raises(RuntimeError), removed_on_failure(run, parents=(parent, run.parent)):
        run.mkdir(parents=True)
        raise RuntimeError
    assert sorted(p.name for p in parent.iterdir()) == ["other"]
    with removed_on_failure(run, parents=(parent, run.parent)):  # success: everything stays
        run.mkdir(parents=True)
    assert run.is_dir()


# ------------------------------------------------------------------------------------------------------ warnings
def _python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-W", "default", "-c", code], capture_output=True, text=True, timeout=300)


def test_import_prints_nothing_on_stderr():
    """gymnasium-robotics' Adroit notice (a print to stderr on its import) no longer shows."""
    process = _python("import sb3_ve")
    assert process.returncode == 0 and process.stderr == ""


def test_other_warnings_and_notices_still_show():
    """Only that one message is dropped: warnings and gymnasium-robotics' other notices still reach stderr."""
    process = _python(
        "import importlib.metadata, warnings, farama_notifications\n"
        "version = importlib.metadata.version('gymnasium_robotics')\n"
        "farama_notifications.notifications['gymnasium_robotics'] = {version: 'another gymnasium-robotics notice'}\n"
        "import sb3_ve\n"
        "warnings.warn('a user warning')\n"
    )
    assert process.returncode == 0, process.stderr
    assert "another gymnasium-robotics notice" in process.stderr
    assert "UserWarning: a user warning" in process.stderr
    assert "Adroit" not in process.stderr
