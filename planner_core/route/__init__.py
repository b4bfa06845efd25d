"""Stage 7, route: the flown path.

The spiral joining over the skeleton's trees (`spiral`), the stop order by `route_order` with its
pruning and 2-opt (`order`, `prune`, `local_search`, `length`), and the certification of every segment
with detours where needed (`certify`, `detours`). A viewpoint that cannot be reached safely is
dropped and reported.
"""

from .certify import finalize
from .detours import DetourPlanner
from .length import estimated_length
from .order import ROUTE_ORDERS, OrderedStops, ShortestOrder, SpiralOrder, StopOrder
from .prune import prune_route
from .spiral import RETRY_STEP_DEG, RouteBuilder
from .stops import Stop, cheapest_insertion, insertion_index
from .local_search import untangle

__all__ = ["DetourPlanner", "OrderedStops", "RETRY_STEP_DEG", "ROUTE_ORDERS", "RouteBuilder", "ShortestOrder",
           "SpiralOrder", "Stop", "StopOrder", "cheapest_insertion", "estimated_length", "finalize", "insertion_index",
           "prune_route", "untangle"]
