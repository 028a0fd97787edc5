"""Entry point: ``python -m forage [overrides] [-m]``, the only place Hydra is used.

argv is normalised first: hydra-core 1.3.8 rejects ``-m``/``--multirun`` placed after an
override (Hydra issue 3053), so the flag is moved to the front wherever it is written.

Before Hydra composes anything, ``check_overrides`` pre-flights the config groups of the command
line: an unknown option (``algorithm=foo``), a misspelt experiment or ``experiment=`` without
``+`` is rejected with one line naming the key, the value and the rule. Keys and types are
OmegaConf's: Hydra composes against the schema ``forage_schema`` (forage.config.ForageConfig), and
``composition_error`` turns the OmegaConf error behind a composition error (an unknown key, a
value of the wrong type) into the same one-line ConfigError; a key added with ``+`` or ``++``,
which Hydra accepts, is rejected by ``forage.config.from_dict`` before the job runs. A single run
then validates its config, simulates and writes one run to the store; a sweep goes through
forage's launcher (forage.launcher), which validates every job first and batches by seed.

Hydra's ``hydra.main`` composes the config once only to read ``hydra.mode`` (``Hydra.get_mode``)
before composing it again to run; ``hydra_run_mode`` answers without composing where no config
file, stored config or override can set ``hydra.mode``, so a single run composes its config once,
and so does a sweep of seeds (its jobs take the master config: ``forage.launcher.master_cell``).

Exit status: 0 success; 2 the configuration was rejected (nothing was written to the store);
1 a run failed (store not writable, simulation error). Either failure prints one line on stderr,
``forage: ...``, instead of a traceback; ``HYDRA_FULL_ERROR=1`` restores Hydra's tracebacks.
"""
from __future__ import annotations

import contextlib
import fnmatch
import logging
import os
import re
import sys
from importlib import resources
from typing import Optional

MULTIRUN_FLAGS = ("-m", "--multirun")
EXIT_FAILED, EXIT_REJECTED = 1, 2


def normalise_argv(argv: list[str]) -> list[str]:
    """Move every -m/--multirun to the front (once), keep the rest in order."""
    flags = [a for a in argv if a in MULTIRUN_FLAGS]
    rest = [a for a in argv if a not in MULTIRUN_FLAGS]
    return (["--multirun"] if flags else []) + rest


from forage import composition  # noqa: E402

# The schema forage_schema, and forage's launcher plugin on sys.path (Hydra finds launchers in the
# hydra_plugins namespace): registered before Hydra composes anything.
composition.register()

import hydra  # noqa: E402
from hydra.core.config_store import ConfigStore  # noqa: E402
from hydra.core.hydra_config import HydraConfig  # noqa: E402
from hydra.core.override_parser.overrides_parser import OverridesParser  # noqa: E402
from hydra.core.override_parser.types import ChoiceSweep, Glob, Override, RangeSweep  # noqa: E402
from hydra.errors import HydraException  # noqa: E402
from hydra.types import RunMode  # noqa: E402
from omegaconf import DictConfig, OmegaConf  # noqa: E402
from omegaconf.errors import OmegaConfBaseException, ValidationError  # noqa: E402

from forage import launcher, progress, runs  # noqa: E402
from forage.config import ConfigError, config_error, from_dict  # noqa: E402
from forage.store import StoreError  # noqa: E402
from forage.trial import SimulationError  # noqa: E402

log = logging.getLogger("forage")

# Set when Hydra first calls the task function: an AssertionError raised before it came from
# composing the config (see ``cli``).
_job_started = False


@hydra.main(version_base="1.3", config_path="pkg://forage.conf", config_name="config")
def main(cfg: DictConfig) -> None:
    """One job: validate the composed config, simulate and write the run (skipped if complete)."""
    global _job_started
    _job_started = True
    try:
        fc = from_dict(launcher.job_config(cfg) if "hydra" in cfg else OmegaConf.to_container(cfg, resolve=True))
    except ConfigError as e:
        print(f"forage: {e}", file=sys.stderr)
        raise SystemExit(EXIT_REJECTED)
    # A bar only for a single run on a terminal: jobs of basic/joblib/submitit sweeps stay silent.
    single = HydraConfig.get().mode == RunMode.RUN
    try:
        with progress.sweep(total=1, desc="forage run", enable=None if single else False) as bar:
            outcomes = runs.execute([fc], bar=bar)
    except (StoreError, SimulationError) as e:
        if not single:
            raise  # a job of a sweep: Hydra records it and the sweep goes on
        print(f"forage: run failed: {type(e).__name__}: {e}", file=sys.stderr)
        raise SystemExit(EXIT_FAILED) from None
    for out in outcomes:
        log.info("forage: run %s %s; store: %s", out.run_id, out.status, fc.store.root)


# ---------------------------------------------------------------------------------------------
# Pre-flight of the command line.


def config_groups() -> dict[str, list[str]]:
    """The config groups under conf/ and their options: {"algorithm": ["modified", "original"], ...}."""
    conf = resources.files("forage.conf")
    return {d.name: sorted(f.name[:-5] for f in d.iterdir() if f.name.endswith(".yaml"))
            for d in sorted(conf.iterdir(), key=lambda d: d.name)
            if d.is_dir() and d.name != "hydra" and not d.name.startswith("_")}


def default_groups() -> list[str]:
    """Groups chosen in the defaults list of conf/config.yaml (changed with ``group=option``)."""
    defaults = OmegaConf.to_container(OmegaConf.create(resources.files("forage.conf").joinpath("config.yaml").read_text()))["defaults"]
    return [k for d in defaults if isinstance(d, dict) for k in d if not k.startswith("override")]


def _choices(o: Override, options: list[str]) -> list:
    """The options an override of a config group asks for (every one of a sweep)."""
    v = o.value()
    if isinstance(v, ChoiceSweep):
        return list(v.list)
    if isinstance(v, Glob):
        return [x for x in options if any(fnmatch.fnmatch(x, g) for g in v.include)] or v.include
    if isinstance(v, RangeSweep):
        return list(o.sweep_string_iterator())
    return [v]


def _shown(o: Override) -> str:
    """The value of an override as written (a sweep as its expression)."""
    return o.get_value_string() if o.is_sweep_override() else o.get_value_element_as_str()


def check_overrides(overrides: list[str]) -> None:
    """Reject an override of a config group that names no option of it, or no group.

    Keys of the schema (``swarm.robots=...``) are left to Hydra and OmegaConf: see
    ``composition_error`` and ``forage.config.from_dict``.

    Args:
        overrides: command-line overrides (``key=value``, ``+key=value``, ``group=option``,
            sweeps such as ``seed=range(20)``); ``hydra.*`` and ``hydra/...`` are left to Hydra.
    Raises:
        ConfigError: naming the key, the value and the rule (valid options).
    """
    groups = config_groups()
    in_defaults = default_groups()
    for o in OverridesParser.create().parse_overrides(overrides):
        key = o.key_or_group
        if key == "hydra" or key.startswith(("hydra.", "hydra/")) or o.is_delete():
            continue
        if key in groups:
            options = groups[key]
            for choice in _choices(o, options):
                if choice is not None and choice not in options:
                    raise ConfigError(key, choice, f"unknown {key}; valid: {', '.join(options)}")
            if key not in in_defaults and not (o.is_add() or o.is_force_add()):
                raise ConfigError(key, _shown(o), f"{key} files are added, not overridden: write +{key}={_shown(o)} "
                                                  f"(valid: {', '.join(options)})")
        elif "/" in key:
            raise ConfigError(key, _shown(o), f"unknown config group; valid: {', '.join(groups)}")


def composition_error(exc: BaseException, overrides: list[str]) -> Optional[ConfigError]:
    """The ConfigError behind an error of Hydra composing the config, or None if there is none.

    Hydra raises OmegaConf's error typing an override against the schema (ConfigKeyError,
    ValidationError, ...) as the ``__cause__`` of its own; ``forage.config.config_error`` words it.

    Args:
        exc: what Hydra raised while composing.
        overrides: the command-line overrides, to name the value of an unknown key (OmegaConf
            carries only the value of a wrong type) and an override reaching below a value.
    """
    cause: Optional[BaseException] = exc
    while cause is not None and not isinstance(cause, OmegaConfBaseException):
        cause = cause.__cause__
    if cause is None or not cause.full_key:
        return None
    key = cause.full_key
    parsed = [o for o in OverridesParser.create().parse_overrides(overrides) if not o.is_hydra_override()]
    below = next((o for o in parsed if o.key_or_group.startswith(f"{key}.")), None)
    if below is not None and isinstance(cause, ValidationError):
        return ConfigError(below.key_or_group, _value(below), f"{key} is a value, it has no keys below it")
    given = next((o for o in parsed if o.key_or_group == key.partition("[")[0]), None)
    return config_error(cause, _value(given) if cause.value is None and given is not None else cause.value)


def _value(o: Override):
    """The value of an override (a sweep as written)."""
    return _shown(o) if o.is_sweep_override() else o.value()


# ---------------------------------------------------------------------------------------------
# Hydra's run-mode detection.

# A ``mode`` key in a config file (not in a comment), the only way a file can set hydra.mode.
_MODE_KEY = re.compile(r"^[^#\n]*\bmode\s*:", re.MULTILINE)


def _conf_files(node) -> list:
    """Every .yaml file under a directory of the forage.conf package."""
    out = []
    for child in node.iterdir():
        if child.is_dir():
            out += _conf_files(child)
        elif child.name.endswith(".yaml"):
            out.append(child)
    return out


def _stored_mode(node) -> bool:
    """Whether a config of Hydra's ConfigStore sets ``hydra.mode`` (or ``mode``, for the configs
    of Hydra's own groups), walking the store's groups."""
    if isinstance(node, dict):
        return any(_stored_mode(v) for v in node.values())
    cfg = getattr(node, "node", None)
    if not OmegaConf.is_dict(cfg):
        return False
    under_hydra = (getattr(node, "group", None) or "").startswith("hydra")
    keys = ("hydra.mode", "mode") if under_hydra else ("hydra.mode",)
    return any(OmegaConf.select(cfg, k, default=None, throw_on_missing=False) is not None for k in keys)


def run_mode_is_unset(args) -> bool:
    """Whether nothing this command composes can set ``hydra.mode``, so that Hydra's
    ``Hydra.get_mode`` would return None (the default of its schema, ``HydraConf.mode``).

    Conservative: False where Hydra reads other config files (``--config-dir``, ``--config-name``,
    ``--config-path``), an override names ``hydra.mode``, ``hydra.searchpath`` or the ``hydra``
    node, or a file of forage.conf holds a ``mode:`` key anywhere. (The configs of Hydra's
    ConfigStore, filled in as Hydra discovers its plugins, are looked at by ``hydra_run_mode``.)

    Args:
        args: Hydra's parsed command line (``hydra._internal.utils.get_args_parser``).
    """
    if args.config_name or args.config_path or args.config_dir:
        return False
    try:
        keys = [o.key_or_group for o in OverridesParser.create().parse_overrides(args.overrides)]
    except HydraException:
        return False
    if any(k == "hydra" or k.startswith(("hydra.mode", "hydra.searchpath")) for k in keys):
        return False
    return not any(_MODE_KEY.search(f.read_text()) for f in _conf_files(resources.files("forage.conf")))


@contextlib.contextmanager
def hydra_run_mode(args):
    """Within the block, Hydra's run-mode detection answers without composing where
    ``run_mode_is_unset``.

    ``hydra.main`` (``hydra._internal.utils._run_hydra``) calls ``Hydra.get_mode(config_name,
    overrides)`` before a run or a sweep: it composes the whole config only to read
    ``hydra.mode`` (None unless a config or an override sets it) and ``_run_app`` then adds
    ``hydra.mode=RUN`` or ``hydra.mode=MULTIRUN`` as ``-m`` says and composes the config again.
    Hydra has no public way to skip that first composition, so ``Hydra.get_mode`` is replaced for
    the block by one that returns None, Hydra's own answer there. It still calls Hydra's where a
    config of the ConfigStore sets a mode (looked at when Hydra asks, once every plugin has
    stored its configs). tests/test_cli.py pins the internals this relies on (the call, its
    signature, what ``_run_app`` does with None, Hydra's answer for forage's configs).
    """
    from hydra._internal.hydra import Hydra

    if not run_mode_is_unset(args):
        yield
        return
    real = Hydra.get_mode

    def get_mode(self, config_name, overrides):
        if _stored_mode(ConfigStore.instance().repo):
            return real(self, config_name=config_name, overrides=overrides)
        return None

    Hydra.get_mode = get_mode
    try:
        yield
    finally:
        Hydra.get_mode = real


# ---------------------------------------------------------------------------------------------
# One line instead of a traceback.


def one_line(exc: BaseException) -> str:
    """Hydra's and OmegaConf's multi-line error messages (and their causes) as one line."""
    parts: list[str] = []
    e: BaseException | None = exc
    while e is not None and len(parts) < 4:
        text = getattr(e, "msg", None) if isinstance(e, OmegaConfBaseException) else None
        out: list[str] = []
        for line in (text or str(e)).splitlines():
            if line.startswith("Config search path:") or line.startswith("Set the environment variable"):
                break
            s = line.strip()
            if not s or s.startswith(("full_key:", "reference_type=", "object_type=", "See https://hydra.cc")):
                continue
            if line.startswith("\t") and out:
                out[-1] += (" " if out[-1].endswith(":") else ", ") + s
            else:
                out.append(s)
        msg = "; ".join(out)
        if msg and msg not in parts:
            parts.append(msg)
        e = e.__cause__
    return ": ".join(parts) or type(exc).__name__


def _rejected(message: str) -> SystemExit:
    print(f"forage: {message}", file=sys.stderr)
    return SystemExit(EXIT_REJECTED)


def cli() -> None:
    """``python -m forage``: pre-flight the overrides, run Hydra, turn its errors into one line."""
    # Hydra has no public API for its command-line parser (hydra.main parses sys.argv itself);
    # forage needs the overrides before Hydra composes them, to pre-flight the config groups and
    # to name the value in a composition error. hydra._internal.utils.get_args_parser is the
    # parser hydra.main uses, so both read the command line alike.
    from hydra._internal.utils import get_args_parser

    sys.argv[1:] = normalise_argv(sys.argv[1:])
    runs.arrow_without_pandas()   # composing, simulating and writing need no pandas
    args, _ = get_args_parser().parse_known_args(sys.argv[1:])
    user_full_error = os.environ.get("HYDRA_FULL_ERROR") == "1"
    if not (args.shell_completion or args.config_name or args.config_path or args.config_dir):
        try:
            check_overrides(args.overrides)
        except ConfigError as e:
            raise _rejected(str(e)) from None
        except HydraException as e:  # a malformed override
            raise _rejected(f"invalid override: {one_line(e)}") from None
    if user_full_error:
        with hydra_run_mode(args):
            main()
        return
    # Hydra prints its errors over several lines (or as a traceback) unless HYDRA_FULL_ERROR is
    # set, in which case it re-raises them: set it and print them here as one line.
    os.environ["HYDRA_FULL_ERROR"] = "1"
    try:
        with hydra_run_mode(args):
            main()
    except (HydraException, OmegaConfBaseException) as e:  # composition: before any job ran
        err = composition_error(e, args.overrides)
        raise _rejected(str(err) if err is not None else f"invalid config: {one_line(e)}") from None
    except AssertionError:
        # OmegaConf 2.3 asserts instead of raising a ConfigTypeError when an override reaches
        # below a null structured node (omry/omegaconf#1035, fixed by #1281); in forage's schema
        # that is algorithm.pickup, null for the original algorithm. No public API says where
        # the AssertionError was raised: one raised before Hydra called the task function came
        # from composing the config.
        if _job_started:
            raise
        parsed = OverridesParser.create().parse_overrides(args.overrides)
        pickup = next((o for o in parsed if o.key_or_group.startswith("algorithm.pickup.")), None)
        if pickup is not None:
            raise _rejected(str(ConfigError(pickup.key_or_group, _value(pickup),
                                            "algorithm.pickup is null here: pick-up parameters apply only to "
                                            "algorithm=modified (select it with algorithm=modified or +experiment=set2)"))) from None
        raise _rejected(f"invalid config: an override reaches below a null key ({' '.join(args.overrides)})") from None
    except (StoreError, SimulationError, OSError) as e:
        print(f"forage: run failed: {type(e).__name__}: {e}", file=sys.stderr)
        raise SystemExit(EXIT_FAILED) from None
    finally:
        os.environ.pop("HYDRA_FULL_ERROR", None)


if __name__ == "__main__":
    cli()
