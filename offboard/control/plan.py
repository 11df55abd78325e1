"""What a PF-MPC planning step produces, kept for inspection (Fig. 4, tests).

``Plan`` is the paper's planner's: paths resampled inside the horizon, with their ancestry.
``RolloutPlan`` is the improved planner's: M rollouts that are never resampled, averaged.
Both give ``PlanView``: the input to apply, the chosen sequence, the costs, and per path the
predicted positions and inputs.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Protocol, overload, runtime_checkable

import numpy as np


@runtime_checkable
class PlanView(Protocol):
    """u (4,): input to apply now. sequence (N_P, 4): the planned inputs. cost (M,): eq. 29."""

    @property
    def u(self) -> np.ndarray: ...

    @property
    def sequence(self) -> np.ndarray: ...

    @property
    def cost(self) -> np.ndarray: ...

    def trajectories(self) -> np.ndarray:
        """Predicted positions (M, N_P + 1, 3) NED m of every path."""
        ...

    def input_sequences(self) -> np.ndarray:
        """Inputs (N_P, M, 4) each path applied at each horizon step."""
        ...


def path_slots(ancestors: list[np.ndarray | None], final: np.ndarray) -> np.ndarray:
    """Slot index (N_P + 1, K) at every horizon step of the ancestors of final slots (K,);
    ancestors holds per step the resampling indices (M,), or None where it did not resample."""
    n = len(ancestors)
    slots = np.empty((n + 1, len(final)), dtype=int)
    s = np.asarray(final)
    slots[n] = s
    for j in range(n - 1, -1, -1):
        anc = ancestors[j]
        if anc is not None:
            s = anc[s]
        slots[j] = s
    return slots


@dataclass(frozen=True)
class Plan:
    """The outcome of one step of the paper's planner.

    u (4,): the input to apply now, first input of the chosen surviving path.
    sequence (N_P, 4): that path's whole input sequence. cost (M,): eq. 29 per final particle.
    best: index of the chosen final particle. states: list of N_P + 1 arrays (M, 12): the
    filter particles, then the prediction after each horizon step j, stored before that step's
    resampling. ancestors: per step the resampling indices (M,), or None when it did not
    resample. inputs (N_P, M, 4): the input each slot applied at step j. resamples: how many
    horizon steps resampled.
    """

    u: np.ndarray
    sequence: np.ndarray
    cost: np.ndarray
    best: int
    states: list[np.ndarray]
    ancestors: list[np.ndarray | None]
    inputs: np.ndarray
    resamples: int

    def path_slots(self, final: np.ndarray) -> np.ndarray:
        """Slot index (N_P + 1, K) at every horizon step of the ancestors of final slots (K,)."""
        return path_slots(self.ancestors, final)

    def trajectories(self) -> np.ndarray:
        """Predicted positions (M, N_P + 1, 3) of every surviving path, along its ancestry."""
        m = self.states[0].shape[0]
        slots = self.path_slots(np.arange(m))
        # states[0] is indexed like step 0's slots; states[j + 1] was stored before step j's
        # resampling, so it is indexed by step j's slots.
        pos = [self.states[0][slots[0], :3]]
        pos += [self.states[j + 1][slots[j], :3] for j in range(len(self.ancestors))]
        return np.stack(pos, axis=1)

    def input_sequences(self) -> np.ndarray:
        """Inputs (N_P, M, 4) of every surviving path, along its ancestry."""
        slots = self.path_slots(np.arange(self.inputs.shape[1]))[:-1]  # (N_P, M)
        return np.take_along_axis(self.inputs, slots[:, :, None], axis=1)


class LazyStates(Sequence[np.ndarray]):
    """A plan's states, the list of N_P + 1 arrays (M, 12) that ``compute()`` returns, computed
    when first read: the compiled improved planner costs its rollouts without storing their
    states and re-runs the same deterministic rollout (the same bits) only for whoever looks
    at them (plots, tests); a flight never does."""

    def __init__(self, compute: Callable[[], list[np.ndarray]]) -> None:
        self._compute: Callable[[], list[np.ndarray]] | None = compute
        self._states: list[np.ndarray] | None = None

    def _list(self) -> list[np.ndarray]:
        if self._states is None:
            assert self._compute is not None
            self._states = self._compute()
            self._compute = None  # drop the rollout's inputs
        return self._states

    @overload
    def __getitem__(self, i: int) -> np.ndarray: ...

    @overload
    def __getitem__(self, i: slice) -> Sequence[np.ndarray]: ...

    def __getitem__(self, i: int | slice) -> np.ndarray | Sequence[np.ndarray]:
        return self._list()[i]

    def __len__(self) -> int:
        return len(self._list())

    def __iter__(self) -> Iterator[np.ndarray]:
        return iter(self._list())


@dataclass(frozen=True)
class RolloutPlan:
    """The outcome of one step of the improved planner: M rollouts, never resampled.

    u (4,): the input to apply now, sequence[0]. sequence (N_P, 4): the weighted average of the
    rollouts' inputs (or the best-weighted rollout's without averaging). cost (M,): eq. 29 per
    rollout. states: N_P + 1 arrays (M, 12), a list or a ``LazyStates``: the filter particles,
    then each step's prediction. inputs (N_P, M, 4): the input rollout m applied at step j.
    """

    u: np.ndarray
    sequence: np.ndarray
    cost: np.ndarray
    states: Sequence[np.ndarray]
    inputs: np.ndarray

    def trajectories(self) -> np.ndarray:
        """Predicted positions (M, N_P + 1, 3) of every rollout."""
        return np.stack([x[:, :3] for x in self.states], axis=1)

    def input_sequences(self) -> np.ndarray:
        """Inputs (N_P, M, 4) of every rollout."""
        return self.inputs
