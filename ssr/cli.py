"""Console entry points that need a wrapper (see ``[project.scripts]`` in pyproject.toml).

``ssr-sweep`` is ``ssr.sweep:cli``, ``ssr-tables`` is ``analysis.tables:main`` and ``ssr-view`` is
``ssr.view:main`` directly; ``ssr.pretrain.main`` returns its results (a list), which a console
script would print as an error, so ``ssr-pretrain`` calls it here and exits 0.
"""
from __future__ import annotations


def pretrain() -> int:
    from ssr.pretrain import main

    main()
    return 0
