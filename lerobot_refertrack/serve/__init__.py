"""The deployment path: ``refertrack-serve`` (WebSocket inference server), its client, and pure pursuit."""
