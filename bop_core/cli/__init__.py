"""The ``bop`` command: a thin face over the pipeline.

Each sub-command lives in its own module and is imported only when invoked, so
``bop --help`` and ``bop plugins`` start fast. To add one, add ``name -> module:attr``
to :data:`COMMANDS`; the attribute must be a ``click.Command``.
"""

from __future__ import annotations

import importlib
import sys

import click

from bop_core.errors import BopError

#: sub-command name -> "module:attribute" of its click command, with a one-line help.
COMMANDS: dict[str, tuple[str, str]] = {
    "plugins": ("bop_core.cli.plugins_cmd:plugins", "List installed backends by kind."),
    "graph": ("bop_core.cli.graph_cmd:graph", "Build a transition graph from demonstrations."),
    "abstract": ("bop_core.cli.abstract_cmd:abstract", "Learn a PDDL domain from a graph."),
    "plan": ("bop_core.cli.plan_cmd:plan", "Plan with a domain and problem, or between nodes."),
    "demo": ("bop_core.cli.demo_cmd:demo", "Run the whole method on a built-in scenario."),
    "train": ("bop_core.cli.train_cmd:train", "Train every operator's skill automaton."),
    "review": ("bop_core.cli.review_cmd:review", "Review flagged judgements of a graph run."),
    "annotate": ("bop_core.cli.annotate_cmd:annotate", "Label demos; --evaluate prints Table 1."),
}


class LazyGroup(click.Group):
    """A click group whose commands are imported on first use."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(COMMANDS)

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        if name not in COMMANDS:
            return None
        target, _ = COMMANDS[name]
        module_name, attr = target.split(":")
        return getattr(importlib.import_module(module_name), attr)

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        rows = [(name, COMMANDS[name][1]) for name in self.list_commands(ctx)]
        with formatter.section("Commands"):
            formatter.write_dl(rows)


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="build-on-priors")
def cli() -> None:
    """Build on Priors: from a few unlabeled skill demonstrations to a PDDL domain and
    closed-loop skills."""


def main(argv: list[str] | None = None) -> int:
    """Console entry point: framework errors become one clear line and exit status 2."""
    try:
        status = cli.main(args=argv, standalone_mode=False)
    except click.exceptions.Exit as exc:
        return exc.exit_code
    except click.ClickException as exc:
        exc.show()
        return exc.exit_code
    except click.exceptions.Abort:
        click.echo("aborted", err=True)
        return 130
    except BopError as exc:
        click.echo(f"error: {exc}", err=True)
        return 2
    # with standalone_mode=False click returns ctx.exit(code)'s code instead of raising
    return status if isinstance(status, int) else 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
