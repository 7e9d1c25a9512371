"""
rosbag2 bag directories: ``metadata.yaml`` written as a recording goes, read back for a bag.

A bag directory (``ros2 bag record -o DIR``) holds ``metadata.yaml`` and the data
files ``DIR_0.mcap``, ``DIR_1.mcap``, ... (``<directory name>_<n>``). The metadata is
rosbag2 Jazzy's ``rosbag2_bagfile_information``, version 9: the keys, their order
and nesting are those of rosbag2_storage's ``yaml.hpp`` (``offered_qos_profiles`` a
YAML sequence, policies as strings; times as ``nanoseconds`` /
``nanoseconds_since_epoch``).

Writing (``MetadataWriter``) is cheap however many files a recording has: the entries
of finished files are rendered to text once, when the file closes, and each update
joins those strings with the few lines that change (totals, topics, the open file),
then replaces the file atomically (write a temporary file, fsync, rename), so a
reader, or a recorder killed mid-update, never sees half a file.

Reading (``resolve_bag``) turns a command-line BAG (an ``.mcap`` file, a bag directory
or its ``metadata.yaml``) into the list of files to read, with one-line errors for
everything that is not a bag. No rclpy here.
"""
from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from pam_bag.reading import BagError

METADATA_FILE = "metadata.yaml"
VERSION = 9  # rosbag2 Jazzy's BagMetadata version
STORAGE_ID = "mcap"
ROS_DISTRO = "jazzy"
ROOT_KEY = "rosbag2_bagfile_information"

# Strings YAML reads back unchanged without quotes (topic and type names, file names, hashes).
_PLAIN = re.compile(r"[A-Za-z_/][A-Za-z0-9_./\-]*")
_RESERVED = frozenset({"true", "false", "yes", "no", "on", "off", "null", "y", "n"})


def data_file_name(directory: Path, index: int) -> str:
    """rosbag2's name of data file ``index`` of a bag directory: ``<dir name>_<index>.mcap``."""
    return f"{Path(os.path.abspath(directory)).name}_{index}.mcap"  # `-o .` names it after the cwd


@dataclass
class FileEntry:
    """One data file of a bag: ``files`` in metadata.yaml (times in ns since the epoch)."""

    path: str               # relative to the bag directory
    starting_time_ns: int = 0
    duration_ns: int = 0
    message_count: int = 0


@dataclass
class TopicEntry:
    """One topic of a bag: ``topics_with_message_count`` in metadata.yaml."""

    name: str
    type: str
    offered_qos_profiles: list = field(default_factory=list)  # one mapping per publisher
    type_description_hash: str = ""
    message_count: int = 0
    serialization_format: str = "cdr"


def _scalar(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if value is None:
        return "~"
    text = str(value)
    if _PLAIN.fullmatch(text) and text.lower() not in _RESERVED:
        return text
    return json.dumps(text)  # a JSON string is a YAML double-quoted scalar


def _emit(value, indent: int) -> list[str]:
    """Block-style YAML lines of a mapping (yaml-cpp's layout: ``- `` indented under its key)."""
    pad = " " * indent
    lines = []
    for key, item in value.items():
        if isinstance(item, dict) and item:
            lines.append(f"{pad}{key}:")
            lines += _emit(item, indent + 2)
        elif isinstance(item, list) and item:
            lines.append(f"{pad}{key}:")
            lines += _emit_sequence(item, indent + 2)
        elif isinstance(item, (dict, list)):
            lines.append(f"{pad}{key}: {'{}' if isinstance(item, dict) else '[]'}")
        else:
            lines.append(f"{pad}{key}: {_scalar(item)}")
    return lines


def _emit_sequence(items: list, indent: int) -> list[str]:
    pad = " " * indent
    lines = []
    for item in items:
        if isinstance(item, dict) and item:
            inner = _emit(item, indent + 2)
            lines.append(f"{pad}- {inner[0].lstrip()}")
            lines += inner[1:]
        else:
            lines.append(f"{pad}- {_scalar(item)}")
    return lines


def _file_entry_text(entry: FileEntry) -> str:
    return "\n".join(_emit_sequence([{
        "path": entry.path,
        "starting_time": {"nanoseconds_since_epoch": entry.starting_time_ns},
        "duration": {"nanoseconds": entry.duration_ns},
        "message_count": entry.message_count,
    }], 4)) + "\n"


def _topic_entry_text(topic: TopicEntry) -> str:
    return "\n".join(_emit_sequence([{
        "topic_metadata": {
            "name": topic.name,
            "type": topic.type,
            "serialization_format": topic.serialization_format,
            "offered_qos_profiles": topic.offered_qos_profiles,
            "type_description_hash": topic.type_description_hash,
        },
        "message_count": topic.message_count,
    }], 4)) + "\n"


def render_metadata(files: list[FileEntry], topics: list[TopicEntry], *,
                    file_texts: list[str] | None = None,
                    path_texts: list[str] | None = None) -> str:
    """
    metadata.yaml for a bag of ``files`` and ``topics``.

    Totals (start, duration, message count) are those of the files. ``file_texts`` /
    ``path_texts``, when given, are the pre-rendered ``files`` / ``relative_file_paths``
    entries of the first ``len(file_texts)`` files (what ``MetadataWriter`` caches).
    """
    file_texts = list(file_texts or [])
    path_texts = list(path_texts or [])
    for entry in files[len(file_texts):]:
        file_texts.append(_file_entry_text(entry))
    for entry in files[len(path_texts):]:
        path_texts.append(f"    - {_scalar(entry.path)}\n")
    timed = [f for f in files if f.message_count or f.starting_time_ns]
    start = min((f.starting_time_ns for f in timed), default=0)
    end = max((f.starting_time_ns + f.duration_ns for f in timed), default=0)
    head = "\n".join([
        f"{ROOT_KEY}:",
        f"  version: {VERSION}",
        f"  storage_identifier: {STORAGE_ID}",
        "  duration:",
        f"    nanoseconds: {end - start}",
        "  starting_time:",
        f"    nanoseconds_since_epoch: {start}",
        f"  message_count: {sum(f.message_count for f in files)}",
    ]) + "\n"
    topic_text = ("  topics_with_message_count:\n" + "".join(_topic_entry_text(t) for t in topics)
                  if topics else "  topics_with_message_count: []\n")
    middle = '  compression_format: ""\n  compression_mode: ""\n'
    paths = ("  relative_file_paths:\n" + "".join(path_texts) if files
             else "  relative_file_paths: []\n")
    entries = "  files:\n" + "".join(file_texts) if files else "  files: []\n"
    tail = f"  custom_data: ~\n  ros_distro: {ROS_DISTRO}\n"
    return head + topic_text + middle + paths + entries + tail


class MetadataWriter:
    """
    Keeps ``DIR/metadata.yaml`` up to date while a bag directory is written.

    ``update`` takes the finished files (whose entries never change again: rendered
    once and cached), the open file (if any) and the topics; it costs one string
    join of the cached entries and one small file replace, never a re-read of data files.
    """

    def __init__(self, directory):
        self.directory = Path(directory)
        self.path = self.directory / METADATA_FILE
        self._finished: list[FileEntry] = []
        self._file_texts: list[str] = []
        self._path_texts: list[str] = []

    def finish_file(self, entry: FileEntry) -> None:
        """Record a data file that is complete (its figures are final)."""
        self._finished.append(entry)
        self._file_texts.append(_file_entry_text(entry))
        self._path_texts.append(f"    - {_scalar(entry.path)}\n")

    @property
    def finished(self) -> list[FileEntry]:
        return list(self._finished)

    def text(self, open_file: FileEntry | None, topics: list[TopicEntry]) -> str:
        files = self._finished + ([open_file] if open_file is not None else [])
        return render_metadata(files, topics, file_texts=self._file_texts,
                               path_texts=self._path_texts)

    def update(self, open_file: FileEntry | None, topics: list[TopicEntry]) -> None:
        """Replace metadata.yaml atomically. Raises OSError (disk full...); the old one stays."""
        text = self.text(open_file, topics).encode()
        temporary = self.path.with_name(f".{METADATA_FILE}.tmp")
        try:
            with open(temporary, "wb") as f:
                f.write(text)
                f.flush()
                os.fsync(f.fileno())
            os.replace(temporary, self.path)
        except OSError:
            temporary.unlink(missing_ok=True)
            raise


# -- reading ------------------------------------------------------------------------------

@dataclass
class BagMetadata:
    """What a reader needs from metadata.yaml."""

    version: int
    storage_identifier: str
    relative_file_paths: list[str]
    files: list[FileEntry]
    message_count: int
    topic_counts: dict[str, int]


@dataclass
class Bag:
    """A BAG argument resolved: the data files to read, in order."""

    path: Path
    files: list[Path]
    metadata: BagMetadata | None = None   # None for a plain .mcap file

    @property
    def is_directory(self) -> bool:
        return self.metadata is not None


def _line_of(exc: yaml.YAMLError) -> str:
    mark = getattr(exc, "problem_mark", None)
    problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
    return f"line {mark.line + 1}: {problem}" if mark is not None else problem


def parse_metadata(text: str, where: str) -> BagMetadata:
    """
    Parse a metadata.yaml text into the reader's view; ``where`` names it in errors.

    Raises
    ------
    BagError
        When the text is not rosbag2 metadata (one line saying why).

    """
    try:
        document = yaml.load(text, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
    except yaml.YAMLError as exc:
        raise BagError(f"{where}: not YAML ({_line_of(exc)})") from None
    info = document.get(ROOT_KEY) if isinstance(document, dict) else None
    if not isinstance(info, dict):
        raise BagError(f"{where}: not rosbag2 metadata (no {ROOT_KEY} mapping)")
    storage = info.get("storage_identifier")
    if storage != STORAGE_ID:
        raise BagError(f"{where}: storage {storage!r} is not supported (only {STORAGE_ID!r} bags)")
    paths = info.get("relative_file_paths")
    if not isinstance(paths, list) or not all(isinstance(p, str) and p for p in paths):
        raise BagError(f"{where}: relative_file_paths is not a list of file names")
    try:
        files = [FileEntry(str(f["path"]), int(f["starting_time"]["nanoseconds_since_epoch"]),
                           int(f["duration"]["nanoseconds"]), int(f["message_count"]))
                 for f in info.get("files") or []]
        topics = {str(t["topic_metadata"]["name"]): int(t["message_count"])
                  for t in info.get("topics_with_message_count") or []}
        count = int(info.get("message_count") or 0)
        version = int(info.get("version") or 0)
    except (KeyError, TypeError, ValueError) as exc:
        raise BagError(f"{where}: malformed entry in files or topics_with_message_count "
                       f"({exc!r})") from None
    return BagMetadata(version, storage, paths, files, count, topics)


def _data_file(directory: Path, name: str) -> Path:
    """
    Return the data file ``name`` of a bag directory, refusing one outside it.

    ``name`` is relative to the directory (or, in pre-Humble bags, to its parent, as
    ``DIR/DIR_0.mcap``); either way the file, symlinks followed, must lie inside the
    directory: nothing outside is opened, read or even looked for.
    """
    root = directory.resolve()
    inside = [candidate for candidate in (directory / name, directory.parent / name)
              if candidate.resolve().is_relative_to(root) and candidate.resolve() != root]
    if not inside:
        raise BagError(f"{directory}: {METADATA_FILE} lists {name!r}, which is outside the bag "
                       "directory: refused (a bag's files must be inside its directory)")
    for candidate in inside:
        if candidate.is_file():
            return candidate
    raise BagError(f"{directory}: {METADATA_FILE} lists {name}, which is missing")


def resolve_bag(path) -> Bag:
    """
    Find the data files of a BAG argument: an .mcap file, a bag directory, or its metadata.yaml.

    Raises
    ------
    BagError
        When there is nothing there, a directory is not a bag (no metadata.yaml), the
        metadata is not rosbag2's, or it lists a file that is missing or outside the
        directory.

    """
    path = Path(path)
    if path.is_file() and path.name == METADATA_FILE:
        path = path.parent
    if not path.exists():
        raise BagError(f"{path}: no such file or directory")
    if not path.is_dir():
        return Bag(path, [path])
    metadata_path = path / METADATA_FILE
    if not metadata_path.is_file():
        mcaps = sorted(p.name for p in path.glob("*.mcap"))
        hint = (f"; it holds {len(mcaps)} .mcap file{'s' if len(mcaps) > 1 else ''} "
                f"({', '.join(mcaps[:3])}{', ...' if len(mcaps) > 3 else ''}): give one of them"
                if mcaps else "")
        raise BagError(f"{path}: a directory without {METADATA_FILE}, "
                       f"so not a bag directory{hint}")
    try:
        text = metadata_path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise BagError(f"{metadata_path}: cannot read ({exc})") from None
    metadata = parse_metadata(text, str(metadata_path))
    files = [_data_file(path, name) for name in metadata.relative_file_paths]
    if not files:
        raise BagError(f"{path}: {METADATA_FILE} lists no data files")
    return Bag(path, files, metadata)


def human_size(size: int) -> str:
    """Return ``size`` bytes as ros2 bag prints it (``512 B``, ``1.5 MiB``)."""
    for unit in ("B", "KiB", "MiB", "GiB"):
        if size < 1024 or unit == "GiB":
            return f"{size:.0f} {unit}" if unit == "B" else f"{size:.1f} {unit}"
        size /= 1024
    return f"{size} B"  # pragma: no cover
