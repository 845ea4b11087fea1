"""couchtrack's real-time side: command line, loop, hardware, sessions and API."""
