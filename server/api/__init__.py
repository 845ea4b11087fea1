"""The REST and websocket API (DESIGN.md contracts)."""
