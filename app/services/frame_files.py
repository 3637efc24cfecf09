"""The files of an extracted bundle: checked at upload, then put in the blob store.

Each frame's ``depth`` must be a single-channel 16-bit PNG (or a 32-bit float TIFF) and
its ``rgb`` a JPEG or PNG, both of the frame camera's width × height. The checks read
headers, verify a PNG's chunk checksums and decode a JPEG at 1/8 scale: cheap enough for
thousands of frames, and they catch a truncated or corrupt file. The full depth decode
happens once, in the worker (app.services.perceive).
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from pathlib import Path

from PIL import Image, UnidentifiedImageError

from app.blobs import BlobStore
from app.db.files import StoredFile
from app.manifest import ManifestIssue
from app.manifest_columns import MAX_ISSUES
from app.session_arrays import SessionArrays

DEPTH_MODES = {"PNG": ("I;16", "I;16B", "I;16L", "I"), "TIFF": ("I;16", "I;16B", "F")}
RGB_FORMATS = ("JPEG", "PNG")
RGB_MODES = ("RGB", "RGBA", "L", "P")
UNREADABLE = (OSError, UnidentifiedImageError, SyntaxError, ValueError,
              Image.DecompressionBombError)


def _problem(path: Path, kind: str, width: int, height: int) -> str | None:
    """What is wrong with the image at ``path`` as a frame's ``kind``, or None."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            with Image.open(path) as image:
                fmt, mode, size = image.format, image.mode, image.size
                if kind == "depth":
                    if fmt not in DEPTH_MODES or mode not in DEPTH_MODES[fmt]:
                        return (f"a depth image must be a single-channel 16-bit PNG (or a "
                                f"32-bit float TIFF), got {fmt} mode {mode}")
                elif fmt not in RGB_FORMATS or mode not in RGB_MODES:
                    return f"an rgb image must be a JPEG or PNG, got {fmt} mode {mode}"
                if size != (width, height):
                    return (f"the image is {size[0]}x{size[1]}, the camera's is "
                            f"{width}x{height}")
                if fmt == "JPEG":
                    image.draft("RGB", (max(width // 8, 1), max(height // 8, 1)))
                    image.load()
                else:
                    image.verify()  # every chunk's checksum, without decompressing
    except UNREADABLE as exc:
        return f"not a readable image ({exc})"
    return None


def image_issues(arrays: SessionArrays, root: Path) -> list[ManifestIssue]:
    """Frames whose rgb or depth file under ``root`` is not what the contract asks for
    (the files' presence in the bundle was checked before)."""
    issues: list[ManifestIssue] = []
    checked: dict[tuple[str, str, int], str | None] = {}
    for i in range(arrays.n_frames):
        camera = arrays.cameras[int(arrays.frame_camera[i])]
        for kind, paths in (("rgb", arrays.frame_rgb), ("depth", arrays.frame_depth)):
            name = paths[i]
            if name is None:
                continue
            key = (kind, name, int(arrays.frame_camera[i]))
            if key not in checked:
                checked[key] = _problem(root / name, kind, camera.width, camera.height)
            message = checked[key]
            if message is not None:
                issues.append(ManifestIssue(f"frames[{i}].{kind}", f"bad_{kind}",
                                            f"{name!r}: {message}"))
        if len(issues) >= MAX_ISSUES:
            break
    return issues


def _kinds(arrays: SessionArrays, cloud: str | None) -> dict[str, str]:
    kinds = {p: "rgb" for p in arrays.frame_rgb if p is not None}
    kinds.update({p: "depth" for p in arrays.frame_depth if p is not None})
    if cloud is not None:
        kinds[cloud] = "cloud"
    return kinds


def _files(root: Path) -> Iterator[Path]:
    for path in sorted(root.rglob("*")):
        if path.is_file():
            yield path


def put_files(store: BlobStore, root: Path, arrays: SessionArrays,
              cloud: str | None) -> list[StoredFile]:
    """Every file under ``root`` into ``store`` (durable on return), with its kind."""
    kinds = _kinds(arrays, cloud)
    out = []
    for path in _files(root):
        name = path.relative_to(root).as_posix()
        digest = store.put_file(path)
        out.append(StoredFile(name, digest, path.stat().st_size, kinds.get(name, "other")))
    return out
