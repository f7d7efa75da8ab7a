"""The viser 3D view: a local viser server started by the app, proxied at ``/viser/`` behind
the same login (HTTP and WebSocket), with a small JSON summary of its scene."""
