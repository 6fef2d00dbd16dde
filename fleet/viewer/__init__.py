"""The live fleet viewer: Zenoh in, Rerun out (`fleet viewer`)."""
