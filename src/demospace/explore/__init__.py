"""The latent explorer: a local web page with one slider per latent (and gamepad control)
that decodes on the server through the model folder's `TrainedModel`.

    from demospace.explore import Explorer, make_server, start_in_thread
    server = make_server(Explorer("runs/fork"), port=0)   # 127.0.0.1, a free port
    start_in_thread(server); print(server.url)
    ...
    server.shutdown()

    src, z = read_export("exports/wave_20250101-120000_001.json")   # an export: its model and latent
"""

from demospace.explore.core import Explorer
from demospace.explore.errors import ExplorerError, RequestError
from demospace.explore.exports import is_export, read_export
from demospace.explore.server import ExplorerServer, is_loopback, make_server, serve, start_in_thread

__all__ = ["Explorer", "ExplorerError", "ExplorerServer", "RequestError", "is_export", "is_loopback", "make_server",
           "read_export", "serve", "start_in_thread"]
