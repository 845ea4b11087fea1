"""couchtrack's algorithms: pure numpy in, numpy out; no I/O, threads, asyncio or web."""
