"""Progress bars of the synthesis on stderr (tqdm; shown on a terminal only, never with
``--no-progress``): the materialised solve's steps, the streaming search's pairs and bound, and
a count of candidates."""

from __future__ import annotations

import sys

import numpy as np

__all__ = ["BoundProgress", "StepsProgress", "count_progress", "BOUND_FORMAT"]


class StepsProgress:
    """The materialised solve's steps on stderr (a true total: its three steps; no ETA, as the
    steps take unequal times)."""

    NAMES = ("synthesis and verification", "ranking", "metrics")

    def __init__(self, enabled: bool, count: int):
        self.bar = None
        if enabled:
            from tqdm.auto import tqdm

            # disable=None: shown on a terminal only.
            self.bar = tqdm(total=len(self.NAMES), unit="step", file=sys.stderr, leave=False, disable=None,
                            bar_format="{desc}: step {n_fmt}/{total_fmt} [{elapsed}]")
            self.count = count
        self.started = 0

    def __call__(self, name: str) -> None:
        if self.bar is not None:
            self.bar.n = self.started
            self.bar.set_description_str(f"{self.count:,} candidates: {name}", refresh=True)
            self.started += 1

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


#: The streaming bar's line. tqdm writes a postfix as ", <postfix>" itself: the format puts none
#: before it ("pairs evaluated, K-th value 3.2").
BOUND_FORMAT = "{desc}: {n_fmt} pairs evaluated{postfix} [{elapsed}]"


class BoundProgress:
    """Streaming progress on stderr: pairs evaluated and the K-th value (the bound that stops the
    search). The pair total is the whole pair space of the pass, an upper bound the search stops
    far below, so the bar says so and shows no ETA. A hand whose sides are filtered by a
    threshold (:mod:`synth.sides`) may take a second pass at a larger one; the bar names it."""

    def __init__(self, enabled: bool):
        self.enabled, self.bar, self.passes = enabled, None, 0

    def __enter__(self):
        return self

    def start(self, total_pairs: int, tau: float) -> None:
        if not self.enabled:
            return
        from tqdm.auto import tqdm

        self.passes += 1
        desc = f"top-K search (at most {total_pairs:,} pairs; stops at the bound)"
        if np.isfinite(tau):
            desc = f"top-K search, pass {self.passes}: sub-designs up to {tau:.6g}, at most {total_pairs:,} pairs"
        if self.bar is not None:
            self.bar.close()
        self.bar = tqdm(total=None, unit="pairs", file=sys.stderr, leave=False, dynamic_ncols=True, disable=None,
                        desc=desc, bar_format=BOUND_FORMAT)

    def __call__(self, pairs: int, kth: float) -> None:
        if self.bar is not None:
            self.bar.set_postfix_str(f"K-th value {kth:.6g}" if np.isfinite(kth) else "K-th value not yet set",
                                     refresh=False)
            self.bar.update(pairs - self.bar.n)

    def __exit__(self, *exc):
        if self.bar is not None:
            self.bar.close()
        return False


def count_progress(total, unit, enabled):
    from tqdm.auto import tqdm

    return tqdm(total=total, unit=unit, disable=(not enabled) or None, file=sys.stderr, leave=False)
