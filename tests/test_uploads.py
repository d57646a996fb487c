"""Uploads: size limit, known formats only, names never used as paths, written as they arrive.

The streaming tests run a real viser server in-process and drive its upload protocol by calling
the registered handlers with viser's own messages, as the browser's would arrive; the disconnect
test speaks that protocol over a real websocket."""

from __future__ import annotations

import errno
import io
import time
import tracemalloc

import pytest

from sldseg.app.uploads import (
    MAX_HELD_PARTS,
    UploadStreams,
    cloud_suffix,
    cloud_upload_name,
    folder_bytes,
    list_clouds,
)
from tests.test_browser import free_port

MB = 10**6
CLIENT = 7


def test_a_cloud_upload_is_named_afresh_with_no_path_in_it():
    name = cloud_upload_name("../../etc/passwd.ply")
    assert name.startswith("upload-") and name.endswith("-passwd.ply")
    assert ".." not in name and "/" not in name and "\\" not in name
    assert cloud_upload_name("../../etc/passwd.ply") != name
    assert cloud_upload_name("C:\\Users\\me\\scan 1 (final).XYZ").endswith("-scan_1_final.xyz")
    assert cloud_upload_name("....ply").endswith("-cloud.ply")
    with pytest.raises(ValueError, match="unknown cloud format"):
        cloud_upload_name("notes.docx")


def test_partial_files_are_not_clouds_but_count_against_the_quota(tmp_path):
    (tmp_path / "scan.ply").write_bytes(b"x" * 10)
    (tmp_path / ".upload-0123abcd.part").write_bytes(b"x" * 5)
    (tmp_path / ".hidden.ply").write_bytes(b"x" * 3)
    assert list_clouds(tmp_path) == [tmp_path / "scan.ply"]
    assert folder_bytes(tmp_path) == 18 and folder_bytes(tmp_path / "nothing") == 0


class Client:
    """Records what the server tells one browser tab."""

    def __init__(self) -> None:
        self.notes: list[tuple[str, str]] = []

    def add_notification(self, title, body, **_):
        self.notes.append((title, body))


class Wire:
    """One upload button on a real viser server and an ``UploadStreams`` serving it; sends the
    browser's messages through every registered handler, viser's own first."""

    def __init__(self, server, folder, quota=100 * MB, refusal=lambda button, name, size: None) -> None:
        from viser import _messages

        self.server, self.folder, self.messages = server, folder, _messages
        self.button = server.gui.add_upload_button("Upload")
        self.client = Client()
        self.stored: list[tuple[object, str, object]] = []
        self.streams = UploadStreams(server, folder, quota, refusal,
                                     lambda title, body, client: client.add_notification(title, body))
        self.streams.register(self.button, cloud_upload_name, lambda *args: self.stored.append(args))

    def send(self, message, client_id=CLIENT) -> None:
        for handler in self.server.gui._websock_interface._incoming_handlers[type(message)]:
            handler(client_id, message)

    def start(self, transfer, name, size, parts) -> None:
        self.send(self.messages.FileTransferStartUpload(
            source_component_uuid=self.button._impl.uuid, transfer_uuid=transfer, filename=name,
            mime_type="application/octet-stream", part_count=parts, size_bytes=size))

    def part(self, transfer, index, content) -> None:
        self.send(self.messages.FileTransferPart(source_component_uuid=self.button._impl.uuid,
                                                 transfer_uuid=transfer, part_index=index, content=content))

    def files(self) -> list[str]:
        return sorted(p.name for p in self.folder.iterdir()) if self.folder.is_dir() else []

    def acks(self, transfer) -> list[int]:
        buffer = self.server._websock_server._broadcast_buffer.message_from_id.values()
        return [m.transferred_bytes for m in list(buffer)
                if type(m).__name__ == "FileTransferPartAck" and m.transfer_uuid == transfer]


@pytest.fixture(scope="module")
def server():
    import viser

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    yield server
    server.stop()


@pytest.fixture
def wire(server, tmp_path, monkeypatch):
    wire = Wire(server, tmp_path / "uploads")
    monkeypatch.setattr(server, "get_clients", lambda: {CLIENT: wire.client})
    return wire


def part_bytes(index: int, size: int = MB) -> bytes:
    return bytes([index % 251]) * size


def test_an_upload_in_parts_is_written_as_it_arrives_and_never_buffered_whole(wire):
    gui = wire.server.gui
    wire.start("t1", "scan.ply", 5 * MB, 5)
    assert "t1" not in gui._current_file_upload_states  # viser will not buffer its parts
    (partial,) = wire.folder.iterdir()
    assert partial.name.startswith(".upload-") and partial.name.endswith(".part")
    tracemalloc.start()
    try:
        for i in range(5):
            wire.part("t1", i, part_bytes(i))
            if i < 4:
                assert wire.streams.transfers["t1"].held == {} and partial.stat().st_size == (i + 1) * MB
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 2.5 * MB  # the part being written (and the next one made here), never the 5 MB
    assert wire.streams.wait_idle(30)
    ((client, name, path),) = wire.stored
    assert client is wire.client and name == "scan.ply" and path.parent == wire.folder
    assert path.read_bytes() == b"".join(part_bytes(i) for i in range(5))
    assert wire.files() == [path.name] and path.name.endswith("-scan.ply")
    assert wire.acks("t1") == [MB, 2 * MB, 3 * MB, 4 * MB, 5 * MB] and wire.client.notes == []
    assert "t1" not in wire.streams.transfers and "t1" not in gui._current_file_upload_states


def test_parts_out_of_order_are_held_until_their_turn_and_land_in_place(wire):
    wire.start("t2", "scan.xyz", 5 * MB, 5)
    held = []
    for i in (1, 0, 4, 3, 2):
        wire.part("t2", i, part_bytes(i))
        held.append(sorted(wire.streams.transfers["t2"].held) if "t2" in wire.streams.transfers else None)
    assert held == [[1], [], [4], [3, 4], None]
    wire.part("t2", 2, part_bytes(2))  # a duplicate after the end: ignored
    assert wire.streams.wait_idle(30)
    ((_, _, path),) = wire.stored
    assert path.read_bytes() == b"".join(part_bytes(i) for i in range(5)) and wire.files() == [path.name]


def test_duplicate_and_out_of_range_parts_are_ignored(wire):
    wire.start("t3", "scan.ply", 3 * 10, 3)
    wire.part("t3", 0, b"a" * 10)
    wire.part("t3", 0, b"b" * 10)
    wire.part("t3", 5, b"c" * 10)
    wire.part("t3", -1, b"c" * 10)
    wire.part("t3", 2, b"e" * 10)
    wire.part("t3", 2, b"f" * 10)
    wire.part("t3", 1, b"d" * 10)
    assert wire.streams.wait_idle(30)
    ((_, _, path),) = wire.stored
    assert path.read_bytes() == b"a" * 10 + b"d" * 10 + b"e" * 10


def test_parts_too_far_out_of_order_are_refused_not_hoarded(wire):
    count = MAX_HELD_PARTS + 2
    wire.start("t4", "scan.ply", count, count)
    for i in range(count - 1, 0, -1):
        wire.part("t4", i, b"x")
    assert "t4" not in wire.streams.transfers and wire.files() == [] and wire.stored == []
    assert wire.client.notes == [("Upload refused", "'scan.ply': its parts arrived too far out of order")]


def test_a_client_that_sends_more_than_it_announced_is_refused_and_leaves_no_file(wire):
    wire.start("t5", "scan.ply", MB, 2)
    wire.part("t5", 0, part_bytes(0))  # all it announced, in its first part
    wire.part("t5", 1, part_bytes(1))
    assert wire.files() == [] and wire.stored == [] and "t5" not in wire.streams.transfers
    assert wire.client.notes == [("Upload refused", "'scan.ply': more bytes arrived than the 1.0 MB announced")]
    wire.part("t5", 1, part_bytes(1))  # the rest of its parts go nowhere
    assert wire.files() == []


def test_a_client_that_sends_less_than_it_announced_is_refused_and_leaves_no_file(wire):
    wire.start("t6", "scan.ply", 2 * MB, 2)
    wire.part("t6", 0, part_bytes(0, MB // 2))
    wire.part("t6", 1, part_bytes(1, MB // 2))
    assert wire.streams.wait_idle(30)
    assert wire.files() == [] and wire.stored == []
    assert wire.client.notes == [("Upload refused", "'scan.ply': 1.0 MB arrived of the 2.0 MB announced")]


@pytest.mark.filterwarnings("ignore:.*Dropping upload")  # viser's own handler, before ours takes over
@pytest.mark.parametrize("size, parts, message", [
    (0, 0, "'scan.ply' is empty"),
    (10, 0, "'scan.ply': a malformed transfer (0 parts for 10 bytes)"),
    (10, 11, "'scan.ply': a malformed transfer (11 parts for 10 bytes)"),
])
def test_empty_and_malformed_transfers_are_refused_when_announced(wire, size, parts, message):
    wire.start("t7", "scan.ply", size, parts)
    assert wire.client.notes == [("Upload refused", message)]
    assert "t7" not in wire.streams.transfers and "t7" not in wire.server.gui._current_file_upload_states
    assert wire.files() == [] and wire.stored == []


def test_the_owners_rule_refuses_when_announced(server, tmp_path, monkeypatch):
    wire = Wire(server, tmp_path, refusal=lambda button, name, size: f"{name!r} no" if size > 5 else None)
    monkeypatch.setattr(server, "get_clients", lambda: {CLIENT: wire.client})
    wire.start("t8", "scan.ply", 6, 1)
    assert wire.client.notes == [("Upload refused", "'scan.ply' no")] and wire.files() == []


def test_the_quota_counts_the_bytes_still_to_arrive(server, tmp_path, monkeypatch):
    wire = Wire(server, tmp_path / "uploads", quota=10 * MB)
    monkeypatch.setattr(server, "get_clients", lambda: {CLIENT: wire.client})
    wire.start("a", "a.ply", 6 * MB, 6)
    wire.part("a", 0, part_bytes(0))
    assert wire.streams.incoming_bytes() == 5 * MB
    wire.start("b", "b.ply", 6 * MB, 6)  # the folder holds 1 MB, but 5 MB more are on their way
    assert wire.client.notes == [("Upload refused", "'b.ply': the upload folder holds 6 MB "
                                  "(5 MB of it still arriving) of its 10 MB quota")]
    assert "b" not in wire.streams.transfers
    for i in range(1, 6):
        wire.part("a", i, part_bytes(i))
    assert wire.streams.wait_idle(30) and wire.streams.incoming_bytes() == 0
    wire.start("c", "c.ply", 5 * MB, 5)
    assert wire.client.notes[-1] == ("Upload refused", "'c.ply': the upload folder holds 6 MB of its 10 MB quota")
    wire.start("d", "d.ply", 4 * MB, 4)
    assert "d" in wire.streams.transfers and len(wire.client.notes) == 2


class FullDisk(io.FileIO):
    """A partial file on a full disk: it is created, but no byte fits."""

    def write(self, data):
        raise OSError(errno.ENOSPC, "No space left on device")


def test_a_full_disk_fails_the_upload_with_one_notification_and_no_partial_file(wire):
    wire.streams.opener = lambda path: FullDisk(path, "xb")
    wire.start("t9", "scan.ply", 2 * MB, 2)
    assert len(wire.files()) == 1  # the partial file exists, empty
    wire.part("t9", 0, part_bytes(0))
    wire.part("t9", 1, part_bytes(1))
    assert wire.client.notes == [("Upload failed", "scan.ply: cannot be stored (No space left on device)")]
    assert wire.files() == [] and wire.stored == [] and "t9" not in wire.streams.transfers


def test_stale_partial_files_are_removed_when_the_server_starts(server, tmp_path):
    (tmp_path / ".upload-0123abcd.part").write_bytes(b"left by a killed server")
    (tmp_path / "upload-0123abcd-scan.ply").write_bytes(b"a cloud")
    Wire(server, tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["upload-0123abcd-scan.ply"]


def test_a_tab_closed_mid_upload_leaves_no_partial_file(server, tmp_path):
    """Over a real websocket: the browser's messages, then the tab goes away."""
    import msgspec
    import viser
    from websockets.sync.client import connect

    wire = Wire(server, tmp_path / "uploads")
    url = f"ws://127.0.0.1:{server.get_port()}"
    with connect(url, subprotocols=[f"viser-v{viser.__version__}"], max_size=None) as ws:
        start = wire.messages.FileTransferStartUpload(
            source_component_uuid=wire.button._impl.uuid, transfer_uuid="gone", filename="scan.ply",
            mime_type="application/octet-stream", part_count=5, size_bytes=5 * MB)
        ws.send(msgspec.msgpack.encode(start.as_serializable_dict()))
        for i in range(2):
            part = wire.messages.FileTransferPart(source_component_uuid=wire.button._impl.uuid,
                                                  transfer_uuid="gone", part_index=i, content=part_bytes(i))
            ws.send(msgspec.msgpack.encode(part.as_serializable_dict()))
        assert wait_for(lambda: wire.acks("gone")[-1:] == [2 * MB])
        (partial,) = wire.folder.iterdir()
        assert partial.stat().st_size == 2 * MB
    assert wait_for(lambda: wire.files() == [] and wire.streams.transfers == {})
    assert wire.stored == []


def wait_for(condition, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


def test_suffixes():
    assert cloud_suffix("a.LAZ") == ".laz"
    assert cloud_suffix("a.xyzn") == ".xyzn"
    assert cloud_suffix("a.ply.txt") == ".txt"
    assert cloud_suffix("a.json") is None
