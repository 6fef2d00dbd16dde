"""The coordinator's state: SQLAlchemy tables, the database engine and the blob store."""
