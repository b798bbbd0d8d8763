"""``drops validate`` / ``gc``: a scene folder checked against the format, the artifact store cleaned."""

from __future__ import annotations

import click


@click.command()
@click.argument("scene")
def validate(scene):
    """Check a scene folder against scene format v1; lists every problem (exit 2 if any)."""
    from drops_core.errors import SceneValidationError
    from drops_core.scene import resolve_scene
    from drops_core.scene.validate import validate_scene

    root = resolve_scene(scene)
    problems = validate_scene(root)
    if problems:
        raise SceneValidationError(root, problems)
    click.echo(f"{root}: valid scene format v1")


@click.command()
@click.option("--dry-run", is_flag=True, help="Only list what would be removed.")
def gc(dry_run):
    """Remove artifacts that the last run of no profile used (built or cached), and leftovers of interrupted runs;
    scenes a live run holds are skipped."""
    from drops_core.pipeline import ArtifactStore

    report = ArtifactStore().gc(dry_run=dry_run)
    for p in report.removed:
        click.echo(("would remove " if dry_run else "removed ") + str(p))
    for held in report.skipped:
        click.echo(f"skipped: {held}")
    click.echo(f"{len(report.removed)} folder(s) {'to remove' if dry_run else 'removed'}")


COMMANDS = (validate, gc)
