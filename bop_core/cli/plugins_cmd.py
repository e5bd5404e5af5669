"""``bop plugins``: every installed backend by kind, name and distribution, then any
plugin that failed to load or registered a bad backend."""

from __future__ import annotations

import json

import click

from bop_core.plugins import backends_by_kind, list_backends, normalize_kind, plugin_errors


@click.command("plugins")
@click.option("--json", "as_json", is_flag=True,
              help="Print {'backends': [...], 'errors': [...]} as JSON instead of tables.")
@click.option("--kind", default=None, metavar="KIND",
              help="Only this backend kind (annotator, abstraction_solver, planner, "
                   "skill_policy, platform, perception).")
def plugins(as_json: bool, kind: str | None) -> None:
    """List installed backends by kind, name and providing distribution."""
    wanted = normalize_kind(kind) if kind is not None else None
    backends = list_backends(wanted)
    errors = plugin_errors()
    if as_json:
        payload = {"backends": [b.model_dump() for b in backends],
                   "errors": [e.model_dump() for e in errors]}
        click.echo(json.dumps(payload, indent=2))
        return

    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    console = Console()
    table = Table(title="Installed backends", show_lines=False)
    for column in ("Kind", "Name", "Distribution", "Description"):
        table.add_column(column)
    for group_kind, infos in backends_by_kind(backends).items():
        if wanted is not None and group_kind != wanted:
            continue
        if not infos:
            table.add_row(group_kind, "[dim](none)[/dim]", "", "")
        for info in infos:
            table.add_row(info.kind, info.name, info.distribution, info.description)
    console.print(table)
    if errors:
        console.print(f"[bold red]Plugin errors ({len(errors)})[/bold red]")
        for error in errors:
            console.print(f"[red]-[/red] {escape(str(error))}", highlight=False, soft_wrap=True)
