"""A content-addressed blob store on disk: a file per sha256, under `<root>/<aa>/<hash>`.

Writes are durable before they return (data fsynced, then the rename, then the folder), so a
database row that names a blob is only committed once the blob itself would survive power loss.
`put_many` writes a batch on a small thread pool: concurrent fsyncs share the file system's
journal commits, which is several times faster than one fsync after another. Writing the same
content twice is a no-op.
"""

from __future__ import annotations

import hashlib
import os
import uuid
from collections.abc import Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from fleet.store.errors import BlobStoreError


class BlobStore:
    def __init__(self, root: Path, io_threads: int = 16) -> None:
        self.root = Path(root)
        # Home camera images: folders 0700 and files 0600, whatever the umask.
        self.root.mkdir(mode=0o700, parents=True, exist_ok=True)
        self._pool = ThreadPoolExecutor(io_threads, thread_name_prefix="fleet-blobs")

    @staticmethod
    def hash_of(data: bytes) -> str:
        return hashlib.sha256(data).hexdigest()

    def path(self, sha256: str) -> Path:
        return self.root / sha256[:2] / sha256

    def has(self, sha256: str) -> bool:
        return self.path(sha256).exists()

    def put(self, data: bytes) -> str:
        """Store `data` durably and return its sha256."""
        return self.put_many([data])[0]

    def put_many(self, blobs: Sequence[bytes]) -> list[str]:
        """Store every blob durably (in parallel) and return their sha256s, in order."""
        digests = (
            list(self._pool.map(self.hash_of, blobs)) if len(blobs) > 1 else [self.hash_of(b) for b in blobs]
        )
        todo = {d: b for d, b in zip(digests, blobs, strict=True) if not self.path(d).exists()}
        if todo:
            list(self._pool.map(self._write_file, todo.keys(), todo.values()))
        return digests

    def _write_file(self, digest: str, data: bytes) -> Path:
        target = self.path(digest)
        if not target.parent.exists():
            target.parent.mkdir(mode=0o700, exist_ok=True)
            fsync(self.root)  # the new folder's entry, durable before any blob in it counts
        # Unique per writer: PIDs repeat across containers (every one's first process is 1).
        tmp = target.with_name(f".{digest}.{uuid.uuid4().hex}.tmp")
        try:
            with open(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600), "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, target)
            # The folder too, in the same task: concurrent fsyncs share the journal's commits.
            fsync(target.parent)
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            raise BlobStoreError(exc.errno, f"cannot store blob {digest[:12]}: {exc.strerror}") from exc
        return target

    def get(self, sha256: str) -> bytes:
        return self.path(sha256).read_bytes()

    def files(self) -> Iterator[tuple[str, float]]:
        """(sha256, modification time) of every blob on disk (temporary files left out)."""
        for folder in self.root.iterdir():
            if folder.is_dir() and len(folder.name) == 2:
                for f in folder.iterdir():
                    if not f.name.startswith("."):
                        try:
                            yield f.name, f.stat().st_mtime
                        except FileNotFoundError:
                            continue

    def delete(self, sha256: str) -> bool:
        try:
            self.path(sha256).unlink()
            return True
        except FileNotFoundError:
            return False

    def close(self) -> None:
        self._pool.shutdown(wait=True)


def fsync(path: Path) -> None:
    """Flush a file's or a folder's entry to the disk (a folder: the names in it)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
