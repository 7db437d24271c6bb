"""The console's REST and websocket API, built by `create_app(config, driver=None, token=None)`."""

from server.api.app import create_app

__all__ = ["create_app"]
