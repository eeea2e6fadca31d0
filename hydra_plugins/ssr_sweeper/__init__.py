"""This project's Hydra sweeper, registered where Hydra looks for plugins (the ``hydra_plugins``
namespace package). Hydra's basic sweeper does the cartesian product; ``ssr.harness.sweeper.sweep`` adds
``all``, the checks before launch, the failure list and the closing summary, with the per-app
parts taken from the app named by ``hydra.sweeper.app`` (see ``ssr/harness/sweeper.py``)."""
from typing import Any, List

from hydra._internal.core_plugins.basic_sweeper import BasicSweeper


class SSRSweeper(BasicSweeper):
    """Configured by ``conf/hydra/sweeper/ssr.yaml``; ``app`` is ``module:attribute`` of an
    ``ssr.harness.sweeper.App`` (set by each app's primary config)."""

    def __init__(self, max_batch_size: int | None = None, params: dict | None = None,
                 app: str | None = None) -> None:
        super().__init__(max_batch_size=max_batch_size, params=params)
        self.app = app

    def sweep(self, arguments: List[str]) -> Any:
        from ssr.harness.sweeper import sweep

        return sweep(self, arguments)
