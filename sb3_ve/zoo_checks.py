"""
Checks of an RL Zoo training set-up that run before it creates anything, and the clean-up of a failed one.

* :func:`check_hyperparameters`: every hyperparameter name of an entry (from a hyperparameter file or
  ``--hyperparams``) must be an argument of the algorithm's constructor or one of RL Zoo's own keys
  (:data:`ZOO_KEYS`); a name that is neither fails with the nearest valid names and where it came
  from, instead of the constructor's ``TypeError`` after the run folder exists;
* :func:`removed_on_failure`: a run folder (and its parents) that a failed set-up created is removed,
  so that no empty run folder is left behind.
"""

from __future__ import annotations

import difflib
import inspect
import shutil
import sys
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

#: keys of an entry that RL Zoo's ExperimentManager reads and removes before it builds the model (rl_zoo3 2.x)
ZOO_KEYS: tuple[str, ...] = (
    "n_timesteps",
    "n_envs",
    "normalize",
    "env_kwargs",
    "monitor_kwargs",
    "frame_stack",
    "env_wrapper",
    "vec_env_wrapper",
    "callback",
    "noise_type",
    "noise_std",
)
#: constructor arguments that RL Zoo passes itself, and the command-line option that sets each
ZOO_SET_ARGUMENTS: dict[str, str] = {
    "env": "--env",
    "seed": "--seed",
    "verbose": "--verbose",
    "device": "--device",
    "tensorboard_log": "-tb/--tensorboard-log",
}
#: constructor arguments that are not hyperparameters
_INTERNAL_ARGUMENTS = ("self", "_init_setup_model")


class HyperparameterError(ValueError):
    """
    A hyperparameter entry that the algorithm (or RL Zoo) would not accept.

    :param message: what is wrong and the fix, one line per problem
    """

    def __init__(self, message: str):
        super().__init__(message)


def constructor_arguments(cls: type) -> tuple[list[str], list[str], bool]:
    """
    The keyword arguments of a class's constructor.

    :param cls: the class
    :return: the argument names (without ``self``), those without a default, and whether it takes ``**kwargs``
    """
    parameters = inspect.signature(cls).parameters.values()
    named = [p for p in parameters if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) and p.name != "self"]
    required = [p.name for p in named if p.default is inspect.Parameter.empty]
    return [p.name for p in named], required, any(p.kind is p.VAR_KEYWORD for p in parameters)


def _suggestion(name: str, valid: Sequence[str]) -> str:
    close = difflib.get_close_matches(name, valid, n=3, cutoff=0.6)
    if close:
        return "did you mean " + " or ".join(repr(match) for match in close) + "?"
    return "no valid name is close."


def _class_path(cls: type) -> str:
    """``package.Class`` when the package exports the class (``sb3_ve.VESAC``), else ``module.Class``."""
    package = cls.__module__.split(".")[0]
    if getattr(sys.modules.get(package), cls.__qualname__, None) is cls:
        return f"{package}.{cls.__qualname__}"
    return f"{cls.__module__}.{cls.__qualname__}"


def check_hyperparameters(
    algo: str,
    algo_class: type,
    hyperparams: Mapping[str, Any],
    source: Callable[[str], str],
) -> None:
    """
    Check the names of a hyperparameter entry before RL Zoo uses it.

    Valid names are the arguments of ``algo_class``'s constructor and :data:`ZOO_KEYS`. A constructor that
    takes ``**kwargs`` rules itself on the names it does not list (they are passed on), unless it only refuses
    them and says why with a ``removed_argument_message(name, value)`` (VESAC: its sb3-ve 0.1 arguments, each
    reported with its new spelling). The keys of
    ``replay_buffer_kwargs`` are checked by :func:`check_replay_buffer_kwargs`, once RL Zoo has evaluated
    ``replay_buffer_class``.

    :param algo: the algorithm's name on the command line (``--algo``)
    :param algo_class: the class RL Zoo builds
    :param hyperparams: the entry, after ``--hyperparams`` overrode the file's values
    :param source: hyperparameter name -> where it came from (e.g. ``"--hyperparams"``, the file and entry)
    :raises HyperparameterError: for every name that fails, one line each
    """
    arguments, required, takes_kwargs = constructor_arguments(algo_class)
    # a constructor whose **kwargs only refuses names (VESAC's sb3-ve 0.1 arguments) explains each refusal
    refusal = getattr(algo_class, "removed_argument_message", None)
    takes_kwargs = takes_kwargs and refusal is None
    valid = sorted((set(arguments) - set(_INTERNAL_ARGUMENTS) - set(ZOO_SET_ARGUMENTS)) | set(ZOO_KEYS))
    where = f"--algo {algo} ({_class_path(algo_class)})"
    problems = []
    for name in hyperparams:
        if name in ZOO_SET_ARGUMENTS:
            problems.append(
                f"{name!r} (from {source(name)}) is set by the command-line option {ZOO_SET_ARGUMENTS[name]}, "
                f"not by a hyperparameter: remove it from {source(name)} and pass {ZOO_SET_ARGUMENTS[name]}."
            )
        elif refusal is not None and refusal(name, hyperparams[name]) is not None:
            problems.append(f"{refusal(name, hyperparams[name])} (from {source(name)})")
        elif name not in valid and name not in arguments and not takes_kwargs:
            problems.append(f"unknown hyperparameter {name!r} (from {source(name)}) for {where}: {_suggestion(name, valid)}")
    for name in required:
        if name not in hyperparams and name not in ZOO_SET_ARGUMENTS and name not in _INTERNAL_ARGUMENTS:
            example = " (e.g. policy: MultiInputPolicy)" if name == "policy" else ""
            problems.append(f"the entry for {where} lacks {name!r}{example}: add it to the entry.")
    if "n_timesteps" not in hyperparams:
        problems.append(
            f"the entry for {where} lacks 'n_timesteps' (RL Zoo reads it even when -n is given): add it to the entry."
        )
    if problems:
        raise HyperparameterError("\n".join(problems) + _valid_names_hint(algo_class))


def check_replay_buffer_kwargs(buffer_class: type, kwargs: Mapping[str, Any], origin: str) -> None:
    """
    Check the names of ``replay_buffer_kwargs`` against the buffer's constructor.

    :param buffer_class: the buffer class (``replay_buffer_class``, once RL Zoo has evaluated it)
    :param kwargs: its keyword arguments (``replay_buffer_kwargs``)
    :param origin: where they came from, for the message
    :raises HyperparameterError: for every name the constructor does not take (none when it takes ``**kwargs``,
        unless the class only refuses them and says why with ``removed_argument_message``)
    """
    arguments, _, takes_kwargs = constructor_arguments(buffer_class)
    refusal = getattr(buffer_class, "removed_argument_message", None)  # **kwargs that only refuse names
    takes_kwargs = takes_kwargs and refusal is None
    valid = [name for name in arguments if name not in _INTERNAL_ARGUMENTS]
    problems = []
    for name in kwargs:
        if refusal is not None and refusal(name, kwargs[name]) is not None:
            problems.append(f"{refusal(name, kwargs[name])} (from {origin})")
        elif name not in arguments and not takes_kwargs:
            problems.append(
                f"unknown replay_buffer_kwargs key {name!r} (from {origin}) for {_class_path(buffer_class)}: "
                f"{_suggestion(name, valid)}"
            )
    if problems:
        raise HyperparameterError("\n".join(problems) + f"\nValid keys: {', '.join(valid)}.")


def _valid_names_hint(algo_class: type) -> str:
    path = _class_path(algo_class)
    return (
        f"\nValid names: the arguments of {path} (help({path}) lists and documents them) "
        f"and RL Zoo's own keys ({', '.join(ZOO_KEYS)})."
    )


@contextmanager
def removed_on_failure(run_folder: str | Path, parents: Sequence[str | Path] = ()) -> Iterator[None]:
    """
    Within the block, folders that a failing block created are removed again.

    The run folder is removed with its contents if it did not exist before the block; each of
    ``parents`` (e.g. ``logs/`` and ``logs/<algo>/``) only if it did not exist before and is empty.
    The block's exception is raised again; a line on stderr names the removed run folder.

    :param run_folder: the folder the block creates
    :param parents: folders above it, outermost first
    """
    run = Path(run_folder)
    new_parents = [Path(folder) for folder in parents if not Path(folder).exists()]
    run_is_new = not run.exists()
    try:
        yield
    except BaseException:
        if run_is_new and run.is_dir():
            shutil.rmtree(run, ignore_errors=True)
            print(f"The set-up failed: removed the run folder {run} it had created.", file=sys.stderr)
        for folder in reversed(new_parents):
            if folder.is_dir() and not any(folder.iterdir()):
                folder.rmdir()
        raise
