"""Views of depthkit data for the Rerun viewer: `.rrd` files of stores, episodes, flights and
reconstructions. Needs the extra ``depthkit[view]`` (rerun-sdk), imported on first use."""

from depthkit.view.errors import ViewError
from depthkit.view.readback import RrdTable, read_rrd
from depthkit.view.store import ViewSummary, view_store

__all__ = ["RrdTable", "ViewError", "ViewSummary", "read_rrd", "view_store"]
