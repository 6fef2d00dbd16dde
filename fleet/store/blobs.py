"""A content-addressed blob store on disk: a file per sha256, under `<root>/<aa>/<bb>/<hash>`.

Writes are durable before they return (data fsynced, then the rename, then the folder), so a
database row that names a blob is only committed once the blob itself would survive power loss.
Writing the same content twice is a no-op.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path


class BlobStoreError(OSError):
    """The blob store could not write (disk full, permissions); nothing was acknowledged."""


class BlobStore:
    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)

    @staticmethod
    def hash_of(data: bytes) -> str:
        return hashlib.sha256(data).hexdigest()

    def path(self, sha256: str) -> Path:
        return self.root / sha256[:2] / sha256[2:4] / sha256

    def has(self, sha256: str) -> bool:
        return self.path(sha256).exists()

    def put(self, data: bytes) -> str:
        """Store `data` durably and return its sha256."""
        digest = self.hash_of(data)
        target = self.path(digest)
        if target.exists():
            return digest
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = target.with_name(f".{digest}.{os.getpid()}.tmp")
        try:
            with open(tmp, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, target)
            _fsync_dir(target.parent)
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            raise BlobStoreError(exc.errno, f"cannot store blob {digest[:12]}: {exc.strerror}") from exc
        return digest

    def get(self, sha256: str) -> bytes:
        return self.path(sha256).read_bytes()

    def delete(self, sha256: str) -> bool:
        try:
            self.path(sha256).unlink()
            return True
        except FileNotFoundError:
            return False


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
