"""The Policy protocol: what the harness needs from a method's policy, and nothing more.

A builder in the registry (``ssr.methods.METHODS``) returns an object that satisfies
:class:`Policy`; ``ssr.methods.build_method`` checks that it does. The harness reads a policy only
through these members: ``ssr.harness.trial.run_trial`` calls ``reset`` and ``act`` and writes the
costs into each trial's row, and ``ssr.harness.jobs`` puts the hashes into each trial's fingerprint
(``ssr.harness.fingerprint``) and the record's provenance.

The decision record that ``act`` returns beside the action is a dict, JSON-able with numpy arrays
allowed, written to the record's ``/decision`` channel (schema: ``ssr.records.JSON_SCHEMAS``).
Every key is the method's own; the harness and the viewers read these when present:

- ``method``: the method's name.
- ``points``: ``[{"px": [row, col], "label": str, "score": float}]``, the candidates a viewer
  draws on the live image (``/live/candidates``, the videos).
- ``pairs`` and ``chosen``: SSR's policy-demo pairs (each with ``policy``, ``demo``,
  ``demo_color`` (px, px, 3) uint8, ``a_d_px``, ``a_l_px``, optional ``a_rematch_px``, ``l2cd``,
  ``ccd``) and the index of the chosen one, drawn by the Fig. 5 view (``ssr.viz.fig5``).
- ``n_tied``: how many candidates tied at the best score; a decision that has it counts in the
  row's ``pair_decisions``, and in ``tied_decisions`` when it is above 1.
- ``step`` is dropped: the harness numbers the steps.
"""
from __future__ import annotations

from typing import Mapping, Protocol, runtime_checkable

from ssr.core.types import Action, Observation


@runtime_checkable
class Policy(Protocol):
    """A method's policy for one fold (the held-out test task), reused across that fold's trials.

    The four properties are constant for the policy's life: they are given at construction or
    derived from what the policy loaded, never set by the harness.
    """

    @property
    def train_steps(self) -> int:
        """Optimiser steps taken on the test task (Table 4): 0 for SSR (the paper's convention)
        and the scripted methods, the fine-tuning steps for SSR-ft, the training steps of SPOT-Q
        and TransporterNet."""

    @property
    def annotated_actions(self) -> int:
        """Annotated actions of the test task the policy used (Table 4): the demos' actions
        for SSR and TransporterNet, the test task's trial actions for SPOT-Q, 0 when none."""

    @property
    def checkpoint_hashes(self) -> Mapping[str, str | None]:
        """``{name: sha256}`` of every checkpoint the policy loaded (``spotq-<task>`` for a SPOT-Q
        network, ``transporter`` for a TransporterNet model; None for a network made in memory):
        in every trial's fingerprint, so a retrained checkpoint makes its trials "changed"."""

    @property
    def demo_hashes(self) -> Mapping[str, str]:
        """``{"demo-<task>-<i>": sha256}`` of every demo file the policy acts from (empty when it
        uses none at test time): in every trial's fingerprint."""

    def reset(self, trial_info: dict) -> None:
        """Start a trial. ``trial_info``: ``seed`` (the initial scene's), ``trial`` (its index),
        ``fold`` and ``world`` (the ``ssr.world.env.BlockWorld``: only privileged methods such
        as the oracle may read it)."""

    def act(self, obs: Observation) -> tuple[Action, dict]:
        """The next action for ``obs`` (its primitive is ``obs.primitive``) and the decision
        record (module docstring)."""
