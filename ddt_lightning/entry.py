"""The ``ddt-lightning`` command: reads the subcommand first, then imports only what that subcommand needs.

``ddt-lightning``, ``--help`` and ``--version`` answer from :data:`COMMANDS` without importing torch or
Lightning (importing Lightning alone takes seconds); each subcommand's own ``--help`` comes from its real parser.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import sys
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NoReturn

if TYPE_CHECKING:
    from ddt_lightning.checks import ConfigError

PROG = "ddt-lightning"
INTERRUPTED = 130  # the shell's status of a process stopped by Ctrl-C
LIGHTNING_CLI = "ddt_lightning.cli:cli_main"
OPTIONS = {"-h, --help": "show this message and exit", "-V, --version": "print the version and exit"}


def help_description(docstring: str) -> str:
    """A command module's docstring as its ``--help`` description: the first paragraph, in plain text."""
    # argparse prints the text as given: the first line alone can stop mid-sentence, and RST's `` shows as is.
    return " ".join(docstring.split("\n\n")[0].split()).replace("``", "")


class CommandParser(argparse.ArgumentParser):
    """An ``argparse`` parser whose refusals are one ``error:`` line and exit status 2, without the usage block.

    A flag must be given in full: a prefix (``--ckp`` for ``--ckpt``) is refused, not taken for the flag it begins.
    """

    def __init__(self, *args: Any, allow_abbrev: bool = False, **kwargs: Any) -> None:
        super().__init__(*args, allow_abbrev=allow_abbrev, **kwargs)

    def error(self, message: str) -> NoReturn:
        """Print ``error: <message>`` on one line, in the project's ``<arg> must be <rule> but got <value>.`` form
        where argparse's wording is one it knows, and exit 2."""
        print(f"error: {project_wording(' '.join(message.split()))}", file=sys.stderr)
        sys.exit(2)


TYPE_RULES = {"int": "an integer", "float": "a number"}
# argparse's refusals (Python 3.11 to 3.13 word them alike), each as a pattern and its project wording.
ARGPARSE_WORDINGS: tuple[tuple[re.Pattern[str], Callable[[re.Match[str]], str]], ...] = (
    (re.compile(r"argument (?P<flag>\S+): invalid (?P<type>\w+) value: (?P<value>.+)"),
     lambda m: f"{m['flag']} must be {TYPE_RULES.get(m['type'], 'a ' + m['type'])} but got {m['value']}."),
    (re.compile(r"argument (?P<flag>\S+): not allowed with argument (?P<other>\S+)"),
     lambda m: f"{m['flag']} must be left out with {m['other']} (one or the other) but got both."),
    (re.compile(r"argument (?P<flag>\S+): expected one argument"),
     lambda m: f"{m['flag']} must be followed by a value but got none."),
    (re.compile(r"one of the arguments (?P<flags>.+) is required"),
     lambda m: f"one of {', '.join(m['flags'].split())} must be given but got none."),
    (re.compile(r"the following arguments are required: (?P<flags>.+)"),
     lambda m: f"{m['flags']} must be given but got none."),
    (re.compile(r"unrecognized arguments: (?P<rest>.+)"),
     lambda m: f"every argument must be one this command takes (--help lists them) but got {m['rest']}."),
)


def project_wording(message: str) -> str:
    """argparse's one-line refusal in the ``<arg> must be <rule> but got <value>.`` form, or as it is."""
    for pattern, reword in ARGPARSE_WORDINGS:
        match = pattern.fullmatch(message)
        if match:
            return reword(match)
    return message


@dataclass(frozen=True)
class Command:
    """A subcommand: its one-line summary and the ``"module:function"`` that runs it, imported only when used.

    A LightningCLI function takes the whole argument list, subcommand first (``None``: it reads ``sys.argv``);
    any other function takes the arguments after the subcommand and returns the exit status.
    """

    summary: str
    target: str
    lightning_cli: bool = False

    def load(self) -> Callable[[list[str] | None], int | None]:
        """Import the target's module and return the function."""
        module_name, function_name = self.target.split(":")
        return getattr(importlib.import_module(module_name), function_name)

    def run(self, argv: list[str], from_sys_argv: bool = False) -> int:
        """Run with ``argv`` (subcommand first; ``from_sys_argv``: it is ``sys.argv[1:]``); returns the status."""
        if self.lightning_cli:
            # LightningCLI reads sys.argv itself, and warns when it is handed the same arguments as well.
            self.load()(None if from_sys_argv else argv)
            return 0
        status = self.load()(argv[1:])
        return 0 if status is None else status


COMMANDS: dict[str, Command] = {
    "fit": Command("train a reward net from preferences, then test its best checkpoint", LIGHTNING_CLI, True),
    "validate": Command("evaluate a model on the validation split", LIGHTNING_CLI, True),
    "test": Command("evaluate a model on the test split", LIGHTNING_CLI, True),
    "predict": Command("predict with a model on the predict split", LIGHTNING_CLI, True),
    "explain": Command("print a checkpoint's rules and write (and log) its diagnostics", "ddt_lightning.explain:main"),
    "sweep": Command("search hyperparameters with Optuna, one MLflow run per trial",
                     "ddt_lightning.sweep.command:main"),
    "policy": Command("train policies on a learned reward (or plan on it) and judge them by the true reward",
                      "ddt_lightning.policy.command:main"),
    "online": Command("ask for the labels that teach the tree most, round after round, and refit on them",
                      "ddt_lightning.online.command:main"),
    "distill": Command("train a soft decision tree to match a trained (neural) reward; log its fidelity",
                       "ddt_lightning.distill.command:main"),
    "label": Command("serve a local page where a person says which snippet is better; export the answers",
                     "ddt_lightning.label.command:main"),
    "ui": Command("serve the MLflow UI and print each experiment's runs-table link", "ddt_lightning.ui:main"),
}


def overview() -> str:
    """The text of ``ddt-lightning --help``: every subcommand with its summary."""
    width = max(len(name) for name in COMMANDS)
    option_width = max(len(flags) for flags in OPTIONS)
    return "\n".join([
        f"usage: {PROG} <command> [options]",
        "",
        "Interpretable reward learning from pairwise preferences with differentiable decision trees.",
        "",
        "commands:",
        *(f"  {name:<{width}}  {command.summary}" for name, command in COMMANDS.items()),
        "",
        "options:",
        *(f"  {flags:<{option_width}}  {text}" for flags, text in OPTIONS.items()),
        "",
        f"Run `{PROG} <command> --help` for a command's options.",
    ])


def run(argv: Sequence[str] | None = None) -> int:
    """Run the subcommand named first in ``argv`` (default: ``sys.argv[1:]``); returns the exit status."""
    from_sys_argv = argv is None
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(overview())
        return 0
    name = argv[0]
    if name in ("-V", "--version"):
        from ddt_lightning import __version__

        print(f"{PROG} {__version__}")
        return 0
    if name.startswith("-"):
        # LightningCLI's own top-level options (--config, --print_config) come before its subcommand.
        return Command("", LIGHTNING_CLI, True).run(argv, from_sys_argv)
    if name not in COMMANDS:
        choices = ", ".join(repr(choice) for choice in COMMANDS)
        print(f"error: command must be one of {{{choices}}} but got {name!r}.", file=sys.stderr)
        return 2
    return COMMANDS[name].run(argv, from_sys_argv)


def main() -> NoReturn:
    """Console-script entry point: runs ``sys.argv[1:]`` and exits with its status.

    A :class:`~ddt_lightning.checks.ConfigError` (an invalid setting or input file), even when wrapped by
    jsonargparse, prints one ``error:`` line and exits with status 2 instead of a traceback; a Ctrl-C that reaches
    here (the command has closed its runs and said so) exits with status 130; any other exception is a bug and
    keeps its traceback.
    """
    import_from_working_folder()
    try:
        status = run()
    except KeyboardInterrupt:
        sys.exit(INTERRUPTED)
    except Exception as error:
        config_error = find_config_error(error)
        if config_error is None:
            raise
        print(f"error: {config_error}", file=sys.stderr)
        sys.exit(2)
    sys.exit(status)


def import_from_working_folder() -> None:
    """Let a config's ``class_path`` name a module in the folder the command runs from, as ``python -m`` does."""
    # A console script's import path starts at its own bin folder, not the working folder, so `my_rewards.MLPReward`
    # would import under `python -m ddt_lightning` and fail under `ddt-lightning`. Last on the path, the folder's
    # files never shadow an installed package.
    folder = os.getcwd()
    if "" not in sys.path and folder not in sys.path:
        sys.path.append(folder)


def find_config_error(error: BaseException) -> ConfigError | None:
    """The :class:`ConfigError` behind ``error``, if any (jsonargparse wraps errors raised while instantiating)."""
    # Imported here: checks imports torch, which only a subcommand that raised can have needed.
    from ddt_lightning.checks import ConfigError

    return next((link for link in exception_chain(error) if isinstance(link, ConfigError)), None)


def exception_chain(error: BaseException) -> Iterator[BaseException]:
    """``error``, then what caused it (``__cause__``, else ``__context__``), and so on, each exception once."""
    seen: set[int] = set()
    current: BaseException | None = error
    while current is not None and id(current) not in seen:
        yield current
        seen.add(id(current))
        current = current.__cause__ or current.__context__
