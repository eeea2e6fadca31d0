"""Console entry points that need a wrapper (see ``[project.scripts]`` in pyproject.toml).

``ssr-sweep`` is ``ssr.sweep:cli``, ``ssr-tables`` is ``analysis.tables:main`` and ``ssr-view`` is
``ssr.viz.rerun:main`` directly; ``ssr-pretrain`` is this module's :func:`pretrain`, which runs
``ssr.pretrain.cli`` (the Hydra app; its exit status is the sweeper's: 0, 1 for a failed job, 2
for bad input, 130 for Ctrl-C) and returns 0.
"""
from __future__ import annotations


def pretrain() -> int:
    from ssr.pretrain import cli

    cli()
    return 0
