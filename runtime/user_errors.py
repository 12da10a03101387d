"""Turn an exception into the one-line message a user sees, or decide it is a bug (the CLI's error funnel).

Project errors (`user_facing`) are printed as they are. Operating-system errors about a path the user chose (disk
full, a folder where a file belongs, no permission) are user errors too: their message names the file and the fix.
Everything else is a bug, shown with its traceback and where to report it.
"""

from __future__ import annotations

import errno

REPORT_BUGS_AT = ("the dynam3d-edge issue tracker (attach the command line, `dynam3d verify` of the build and "
                  "this traceback)")

_OS_FIXES = {
    errno.ENOSPC: "the disk is full: free space or write to another disk",
    errno.EDQUOT: "the disk quota is exhausted: free space or write elsewhere",
    errno.EFBIG: "the file is too large for this filesystem: write to another disk",
    errno.EISDIR: "that is a folder: give a file path",
    errno.ENOTDIR: "part of that path is a file, not a folder: give a folder",
    errno.EACCES: "permission denied: choose a path you can write or fix its permissions",
    errno.EPERM: "operation not permitted: choose another path or fix its permissions",
    errno.EROFS: "the filesystem is read-only: write somewhere else",
    errno.ENOENT: "no such file or folder: check the path",
    errno.EEXIST: "it already exists: choose another name or remove it",
    errno.ENAMETOOLONG: "the name is too long: choose a shorter path",
    errno.ENOTEMPTY: "the folder is not empty: choose another or empty it",
}


# an optional dependency that is missing is an install step left out, not a bug: name the extra that brings it
_EXTRAS = {
    "onnxruntime": "'.[cpu]' (or '.[gpu]' on a CUDA machine)",
    "pyrealsense2": "'.[realsense]'",
    "zenoh": "'.[remote]'",
    "rerun": "'.[viz]'",
    "pybullet": "'.[sim]'",
    "torch": "'.[export]'",
    "transformers": "'.[export]'",
    "onnx": "'.[export]'",
    "gguf": "'.[export]'",
}


def user_message(exc: BaseException) -> str | None:
    """The one-line message for a user error, or None when `exc` is a bug."""
    if isinstance(exc, ModuleNotFoundError) and (exc.name or "").split(".")[0] in _EXTRAS:
        top = (exc.name or "").split(".")[0]
        return f"{top} is not installed and this command needs it: pip install {_EXTRAS[top]}"
    if getattr(exc, "user_facing", False):
        return " ".join(str(exc).split()) or type(exc).__name__
    if isinstance(exc, OSError) and exc.errno in _OS_FIXES:
        where = exc.filename if exc.filename is not None else "a file"
        if exc.filename2 is not None:
            where = f"{where} -> {exc.filename2}"
        return f"{where}: {exc.strerror or errno.errorcode.get(exc.errno, exc.errno)}; {_OS_FIXES[exc.errno]}"
    return None
