"""The output writer knows what stands at an output path: a symlink is written through (its
target replaced, the link kept), a character device or a FIFO is written as it stands (never
replaced by a regular file), a folder, a dangling symlink or a socket is refused. Every node
is made inside pytest's tmp_path (the tests run as root: nothing under /dev is touched)."""

import json
import os
import stat
import threading

import numpy as np
import pytest

from ibs_force.cli import main
from ibs_force.outputs import check_output_path, check_output_paths, write_all

ROOT = os.geteuid() == 0
needs_root = pytest.mark.skipif(not ROOT, reason="os.mknod of a character device needs root")
NULL_DEV = os.makedev(1, 3)  # the kernel's null device: takes every byte
FULL_DEV = os.makedev(1, 7)  # the kernel's full device: every write fails with ENOSPC


def null_device(path):
    os.mknod(path, stat.S_IFCHR | 0o666, NULL_DEV)
    return path


def assert_still_null_device(path):
    st = os.lstat(path)
    assert stat.S_ISCHR(st.st_mode) and st.st_rdev == NULL_DEV


class FifoReader:
    """A FIFO in tmp_path and a thread reading it to its end (so that a writer does not
    block); ``data()`` unblocks the reader if nothing opened the FIFO for writing."""

    def __init__(self, path):
        self.path, self.got = path, None
        os.mkfifo(path)
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self):
        with open(self.path, "rb") as fh:
            self.got = fh.read()

    def data(self) -> bytes:
        self.thread.join(timeout=0.5)
        if self.thread.is_alive():  # no writer came: open and close one for the reader's EOF
            os.close(os.open(self.path, os.O_WRONLY | os.O_NONBLOCK))
        self.thread.join(timeout=30)
        assert not self.thread.is_alive()
        assert stat.S_ISFIFO(os.lstat(self.path).st_mode)  # still a FIFO
        return self.got


def linked(tmp_path, name="out.bin"):
    """A symlink in one folder to an existing file in another: (link, target)."""
    (tmp_path / "there").mkdir(exist_ok=True)
    (tmp_path / "here").mkdir(exist_ok=True)
    target = tmp_path / "there" / name
    target.write_bytes(b"old")
    link = tmp_path / "here" / name
    link.symlink_to(target)
    return link, target


def assert_link_kept(link, target):
    """The link is a link to where it was; its folders hold no temporary file."""
    assert link.is_symlink() and os.readlink(link) == str(target)
    assert sorted(p.name for p in link.parent.iterdir()) == [link.name]
    assert sorted(p.name for p in target.parent.iterdir()) == [target.name]


# --- the writer and the check ---------------------------------------------------------
def test_a_symlink_is_written_through(tmp_path):
    link, target = linked(tmp_path)
    check_output_path(link, "-o")
    write_all({link: b"new content"})
    assert_link_kept(link, target)
    assert target.read_bytes() == b"new content"


def test_a_chain_of_symlinks_reaches_its_final_target(tmp_path):
    link, target = linked(tmp_path)
    outer = tmp_path / "outer.bin"
    outer.symlink_to(link)
    write_all({outer: b"through two links"})
    assert outer.is_symlink() and os.readlink(outer) == str(link)
    assert_link_kept(link, target)
    assert target.read_bytes() == b"through two links"


@needs_root
def test_a_character_device_is_written_not_replaced(tmp_path):
    dev = null_device(tmp_path / "nulldev")
    check_output_path(dev, "-o")
    write_all({dev: b"x" * 100000})
    assert_still_null_device(dev)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["nulldev"]


@needs_root
def test_a_symlink_to_a_character_device_is_written_through(tmp_path):
    dev = null_device(tmp_path / "nulldev")
    link = tmp_path / "link"
    link.symlink_to(dev)
    write_all({link: b"abc"})
    assert link.is_symlink() and os.readlink(link) == str(dev)
    assert_still_null_device(dev)


@needs_root
def test_a_failing_device_leaves_every_file_as_it_was(tmp_path):
    """A full device refuses the write (ENOSPC): an OSError naming it; the regular file of
    the same write_all is not replaced, no temporary file is left."""
    full = tmp_path / "fulldev"
    os.mknod(full, stat.S_IFCHR | 0o666, FULL_DEV)
    keep = tmp_path / "keep.txt"
    keep.write_bytes(b"before")
    with pytest.raises(OSError) as exc:
        write_all({keep: b"after", full: b"data"})
    assert exc.value.filename == str(full)
    assert keep.read_bytes() == b"before"
    assert stat.S_ISCHR(os.lstat(full).st_mode) and os.lstat(full).st_rdev == FULL_DEV
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fulldev", "keep.txt"]


def test_a_fifo_is_written_to_its_reader(tmp_path):
    reader = FifoReader(tmp_path / "pipe")
    check_output_path(reader.path, "-o")
    payload = bytes(range(256)) * 1000  # beyond a pipe's buffer: the writer waits for the reader
    write_all({reader.path: payload})
    assert reader.data() == payload
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pipe"]


def test_a_dangling_symlink_is_refused_and_left_as_it_is(tmp_path):
    link = tmp_path / "dangling"
    link.symlink_to(tmp_path / "elsewhere" / "missing.json")
    with pytest.raises(ValueError, match="does not exist"):
        check_output_path(link, "-o")
    with pytest.raises(ValueError, match="does not exist"):
        write_all({link: b"data"})
    assert link.is_symlink() and not (tmp_path / "elsewhere").exists()


def test_folders_and_sockets_are_refused(tmp_path):
    import socket

    (tmp_path / "dir").mkdir()
    link = tmp_path / "dirlink"
    link.symlink_to(tmp_path / "dir")
    for p in (tmp_path / "dir", link):
        with pytest.raises(ValueError, match="is a folder"):
            check_output_path(p, "--out")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        sock.bind(str(tmp_path / "sock"))
        with pytest.raises(ValueError, match="is a socket"):
            check_output_path(tmp_path / "sock", "--out")
        with pytest.raises(ValueError, match="is a socket"):
            write_all({tmp_path / "sock": b"x"})
    finally:
        sock.close()
    assert stat.S_ISSOCK(os.lstat(tmp_path / "sock").st_mode)


def test_the_check_looks_at_a_symlinks_target(tmp_path, monkeypatch):
    """A read-only target, or a target in a folder that is not writable, behind a writable
    link in a writable folder: refused (root writes anywhere, so os.access is stood in for
    the permissions a user has)."""
    link, target = linked(tmp_path)
    real_access = os.access

    def access_without(denied):
        denied = os.path.realpath(denied)
        return lambda p, mode, **kw: False if os.path.realpath(p) == denied else real_access(p, mode, **kw)

    monkeypatch.setattr(os, "access", access_without(target))
    with pytest.raises(ValueError, match="read-only"):
        check_output_path(link, "-o")
    monkeypatch.setattr(os, "access", access_without(target.parent))
    with pytest.raises(ValueError, match="not writable"):
        check_output_path(link, "-o")
    monkeypatch.setattr(os, "access", access_without(link.parent))  # the link's folder: no temporary file goes there
    assert check_output_path(link, "-o") == link


def test_an_input_behind_a_symlink_and_two_names_for_one_file_are_refused(tmp_path):
    link, target = linked(tmp_path)
    with pytest.raises(ValueError, match="also an input"):
        check_output_path(link, "-o", inputs=[target])
    with pytest.raises(ValueError, match="--out and --camera-out name the same file"):
        check_output_paths((("--out", link), ("--camera-out", target)))
    assert target.read_bytes() == b"old"


# --- every command that writes ----------------------------------------------------------
@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """A rendered image and its camera, four board views through a small camera, a
    one-task sweep file."""
    d = tmp_path_factory.mktemp("inputs")
    assert (
        main(
            [
                "render",
                "--case",
                "9",
                "--size",
                "96x96",
                "--out",
                str(d / "img.png"),
                "--camera-out",
                str(d / "cam.json"),
                "--quiet",
            ]
        )
        == 0
    )
    assert main(["camera", "--size", "640x480", "--fov", "50", "-o", str(d / "board_cam.json")]) == 0
    assert main(["render-board", "--camera", str(d / "board_cam.json"), "-n", "4", "--out", str(d / "boards")]) == 0
    (d / "sweep.toml").write_text('[grid]\ncase = ["sphere:11"]\nsize = [64]\n')
    return d


def _argv(command, inputs, out):
    return {
        "camera -o": ["camera", "--size", "320x240", "-o", out],
        "estimate --overlay": [
            "estimate",
            inputs / "img.png",
            "--camera",
            inputs / "cam.json",
            "--json",
            "--overlay",
            out,
        ],
        "render --out": ["render", "--case", "3", "--size", "64x64", "--out", out, "--quiet"],
        "calibrate -o": [
            "calibrate",
            *sorted((inputs / "boards").glob("*.png")),
            "--model",
            "radial",
            "--refinement",
            "plain",
            "-o",
            out,
            "--json",
        ],
        "sweep --out": ["sweep", inputs / "sweep.toml", "--out", out, "--workers", "0", "--json"],
    }[command]


def _check_content(command, data: bytes):
    """The bytes are the command's output: a camera file, a PNG, a Parquet file."""
    if command in ("camera -o", "calibrate -o"):
        assert len(json.loads(data)["image_size"]) == 2
    elif command == "sweep --out":
        import io

        import pyarrow.parquet as pq

        assert pq.read_table(io.BytesIO(data)).num_rows == 1
    else:
        import cv2

        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        assert img is not None and min(img.shape[:2]) >= 64


COMMANDS = ("camera -o", "estimate --overlay", "render --out", "calibrate -o", "sweep --out")


def _run(capsys, command, inputs, out):
    code = main([str(a) for a in _argv(command, inputs, out)])
    _, err = capsys.readouterr()
    assert code == 0, err


@pytest.mark.parametrize("command", COMMANDS)
def test_each_command_writes_through_a_symlink(capsys, tmp_path, inputs, command):
    link, target = linked(tmp_path, "out.json" if command.endswith("-o") else "out.png")
    _run(capsys, command, inputs, link)
    assert link.is_symlink() and os.readlink(link) == str(target)
    assert target.read_bytes() != b"old"
    _check_content(command, target.read_bytes())
    assert sorted(p.name for p in target.parent.iterdir()) == [target.name]  # no temporary file left


@needs_root
@pytest.mark.parametrize("command", COMMANDS)
def test_each_command_leaves_a_character_device_a_device(capsys, tmp_path, inputs, command):
    dev = null_device(tmp_path / "nulldev")
    _run(capsys, command, inputs, dev)
    assert_still_null_device(dev)


@pytest.mark.parametrize("command", COMMANDS)
def test_each_command_writes_into_a_fifo(capsys, tmp_path, inputs, command):
    reader = FifoReader(tmp_path / "pipe")
    _run(capsys, command, inputs, reader.path)
    _check_content(command, reader.data())
