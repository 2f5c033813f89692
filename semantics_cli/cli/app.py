"""The ``scenesem`` command group: the commands of :mod:`.pipeline` and :mod:`.tools` under one name."""

from __future__ import annotations

import click

from semantics_cli import __version__
from semantics_cli.cli import pipeline, tools
from semantics_cli.render.memory import tune_allocator


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="scenesem")
def cli():
    """Frameblock semantics for rendered USD scenes.

    \b
    Typical run on the bundled scene:
      scenesem info data/table.usda
      scenesem encode data/table.usda -o out/table.encoded.usda --bits 16
      scenesem render out/table.encoded.usda -o 'out/renders/table.####.exr' --spp 16
      scenesem decode out/table.encoded.usda 'out/renders/table.####.exr' -o 'out/semantics/table.####.json'
      scenesem export coco 'out/semantics/table.####.json' -o out/coco
    """


for command in (pipeline.info, pipeline.example, pipeline.encode, pipeline.render, pipeline.decode, pipeline.run_cmd,
                tools.show, tools.corpus, tools.bench, tools.export):
    cli.add_command(command)


def main():
    tune_allocator()
    cli(prog_name="scenesem")
