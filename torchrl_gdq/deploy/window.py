"""The ring buffer of the last ``W`` observations that a windowed core reads."""

from __future__ import annotations

import numpy as np

__all__ = ["ObservationWindow"]


class ObservationWindow:
    """The last ``window`` observations of one robot, oldest first, as in training.

    The env restarts a robot's window at each epoch start (a new goal, a respawn) with every
    frame equal to the first observation; :meth:`restart` does the same, and :meth:`push`
    drops the oldest frame. The exported stacked and LSTM cores read :meth:`frames`, and the
    LSTM starts from a zero state at every decision (it re-reads the whole window).

    Args:
        window: frames ``W`` (>= 1).
        features: features per observation (35).

    Examples:
        >>> w = ObservationWindow(3, 2)
        >>> w.push(np.array([1.0, 1.0]))  # the first observation fills the window
        >>> w.push(np.array([2.0, 2.0]))
        >>> w.frames()[:, 0]
        array([1., 1., 2.], dtype=float32)
        >>> w.restart(np.array([5.0, 5.0]))  # a new goal
        >>> w.frames()[:, 0]
        array([5., 5., 5.], dtype=float32)
    """

    def __init__(self, window: int, features: int):
        if not isinstance(window, int) or window < 1:
            raise ValueError(f"window={window!r} is not allowed: expected an int >= 1")
        self.window = window
        self.features = features
        self._frames = np.zeros((window, features), dtype=np.float32)
        self._start = 0  # index of the oldest frame
        self._empty = True

    def restart(self, observation: np.ndarray) -> None:
        """Every frame becomes ``observation`` ``[F]`` (a new goal or a respawn)."""
        self._frames[:] = self._check(observation)
        self._start = 0
        self._empty = False

    def push(self, observation: np.ndarray) -> None:
        """Append ``observation`` ``[F]``, dropping the oldest (the first one restarts)."""
        if self._empty:
            self.restart(observation)
            return
        self._frames[self._start] = self._check(observation)
        self._start = (self._start + 1) % self.window

    def frames(self) -> np.ndarray:
        """``[W, F]`` float32, oldest first."""
        if self._empty:
            raise RuntimeError("ObservationWindow.frames(): no observation yet; push() one first")
        return np.roll(self._frames, -self._start, axis=0)

    def clear(self) -> None:
        """Forget everything: the next :meth:`push` restarts the window."""
        self._empty = True

    def _check(self, observation: np.ndarray) -> np.ndarray:
        obs = np.asarray(observation, dtype=np.float32)
        if obs.shape != (self.features,):
            raise ValueError(f"observation of shape {obs.shape}: expected ({self.features},)")
        return obs
