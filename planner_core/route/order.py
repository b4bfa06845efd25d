"""The stop order flown, by `route_order`: a strategy per order (as Fields2Cover's route planners: a
base that does the shared steps, each strategy overriding one method).

The shared steps: prune the stops under each bypass rule the strategy allows, reorder what is kept
(the strategy's `reorder`), and fly the order of shortest estimated length (on a tie, the pruning
through certified bypasses only). Keeping only certified bypasses wins where a bypass would cut
through a hollow (a cooling tower), any bypass where racks of plates leave most stops redundant.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..safety import SafetyModel
from .length import estimated_length
from .prune import prune_route
from .stops import Stop, insertion_order
from .local_search import untangle


@dataclass
class OrderedStops:
    """The stops to fly, and how they were got."""

    stops: list[Stop]
    pruned: int              # viewpoints pruned as redundant
    untangle_moves: int      # 2-opt and relocation moves made
    any_bypass: bool         # pruned whatever the bypass (its detour left to the certification)


class StopOrder(ABC):
    """The shared steps of every route order; a strategy overrides `reorder`."""

    # the pruning rules tried: False keeps a redundant stop unless its bypass is certified, True drops
    # it whatever the bypass
    bypass_rules: tuple[bool, ...] = (False, True)

    # whether a cheapest-insertion order of the pruned stops is tried beside the given one
    reorders_fresh = True

    def improve(self, stops: list[Stop], seen_of: Callable[[int], np.ndarray], n_facets: int,
                safety: SafetyModel, views=None, fresh_order: bool = False) -> OrderedStops:
        """`views`: prune_route's book of views (None: the paper's, every facet seen once);
        `fresh_order`: also reorder the pruned stops from a cheapest-insertion order (where a photo
        selection has thinned the spirals), when the strategy allows it."""
        tried = []
        done: dict[tuple, tuple] = {}    # the bypass rules often prune alike: each order is reordered once
        for any_bypass in self.bypass_rules:
            kept, n_pruned = prune_route(stops, seen_of, n_facets, safety, any_bypass=any_bypass, views=views)
            starts = [kept] + ([insertion_order(kept)] if fresh_order and self.reorders_fresh else [])
            for start in starts:
                key = tuple(id(s) for s in start)
                if key not in done:
                    ordered, moves = self.reorder(start, safety)
                    done[key] = (estimated_length(ordered, safety), ordered, moves)
                length, ordered, moves = done[key]
                tried.append((length, any_bypass, ordered, n_pruned, moves))
        _, any_bypass, kept, n_pruned, moves = min(tried, key=lambda t: (t[0], t[1]))
        return OrderedStops(kept, n_pruned, moves, any_bypass)

    @abstractmethod
    def reorder(self, stops: list[Stop], safety: SafetyModel) -> tuple[list[Stop], int]:
        """The pruned stops in the order to fly, and the moves made."""


class ShortestOrder(StopOrder):
    """`shortest`: the spiral order shortened by 2-opt and relocations on certified edges."""

    def reorder(self, stops: list[Stop], safety: SafetyModel) -> tuple[list[Stop], int]:
        return untangle(stops, safety)


class SpiralOrder(StopOrder):
    """`spiral`: the paper's order, spiral by spiral; pruned through certified bypasses only, since an
    uncertified one would be flown as a detour off the spiral."""

    bypass_rules = (False,)
    reorders_fresh = False

    def reorder(self, stops: list[Stop], safety: SafetyModel) -> tuple[list[Stop], int]:
        return stops, 0


# PlanParams.route_order -> its strategy
ROUTE_ORDERS: dict[str, StopOrder] = {"shortest": ShortestOrder(), "spiral": SpiralOrder()}
