"""The coordinator service: embedded Zenoh router, ingest, presence, and (later) scheduling."""
