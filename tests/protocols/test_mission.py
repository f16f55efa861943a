"""Mission protocol state machines: every transition, illegal inputs, and lossy end-to-end runs."""

from __future__ import annotations

import math
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from protocols.mavlink import (
    MavState,
    RoverMode,
    addressed_to,
    command_ack,
    decode_do_set_mode,
    heartbeat,
    mavlink2,
    mission_result_name,
)
from protocols.mission import (
    BasicMissionValidator,
    ClientState,
    GroundMissionClient,
    MissionClientSettings,
    MissionItem,
    MissionProtocolError,
    MissionResult,
    MissionServerSettings,
    ServerState,
    VehicleMissionServer,
    xy_scale,
)
from tests.protocols.lossy_link import LossyLink

GCS = (255, 190)
OTHER_GCS = (254, 190)
VEHICLE = (1, 1)


def wire(msg: Any, src: tuple[int, int] = GCS) -> Any:
    """``msg`` as the receiver sees it after packing by ``src`` (sets the source ids)."""
    packer = mavlink2.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    return mavlink2.MAVLink(None).decode(bytearray(msg.pack(packer)))


def mission(n: int, lat0_deg: float = 35.29) -> list[MissionItem]:
    return [
        MissionItem.waypoint(i, lat0_deg + 1e-5 * i, -111.45 + 2e-5 * i, 0.0, current=int(i == 0))
        for i in range(n)
    ]


def count(n: int, mission_type: int = 0, target: tuple[int, int] = VEHICLE) -> Any:
    return mavlink2.MAVLink_mission_count_message(*target, n, mission_type)


def item_msg(item: MissionItem, target: tuple[int, int] = VEHICLE) -> Any:
    return item.to_message(*target)


def request_int(seq: int, mission_type: int = 0, target: tuple[int, int] = VEHICLE) -> Any:
    return mavlink2.MAVLink_mission_request_int_message(*target, seq, mission_type)


def ack(result: int, mission_type: int = 0, target: tuple[int, int] = VEHICLE) -> Any:
    return mavlink2.MAVLink_mission_ack_message(*target, result, mission_type)


def only(out: list[Any], kind: str) -> Any:
    assert len(out) == 1, out
    assert out[0].get_type() == kind, out
    return out[0]


def upload(
    server: VehicleMissionServer,
    items: list[MissionItem],
    src: tuple[int, int] = GCS,
    now: float = 0.0,
) -> Any:
    """Run a clean upload directly against the server; returns its final reply."""
    out = server.handle(wire(count(len(items)), src), now)
    for it in items:
        req = only(out, "MISSION_REQUEST_INT")
        assert req.seq == it.seq
        out = server.handle(wire(item_msg(it), src), now)
    return only(out, "MISSION_ACK")


# --- MissionItem ----------------------------------------------------------------------------


def test_item_validation_names_the_bad_value() -> None:
    with pytest.raises(ValueError, match=r"seq.*-1"):
        MissionItem(seq=-1, frame=3, command=16)
    with pytest.raises(ValueError, match=r"x.*4294967296"):
        MissionItem(seq=0, frame=3, command=16, x=2**32)
    with pytest.raises(ValueError, match="param1"):
        MissionItem(seq=0, frame=3, command=16, param1="1")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="lat_deg"):
        MissionItem.waypoint(0, math.nan, 0.0)


def test_legacy_mission_item_scales_float_coordinates() -> None:
    legacy = mavlink2.MAVLink_mission_item_message(
        1, 1, 0, 3, 16, 1, 1, 0, 0, 0, 0, 35.1234567, -111.7654321, 5.0, 0
    )
    item = MissionItem.from_message(wire(legacy))
    # float32 on the wire: ~1 m of resolution, which is why MISSION_ITEM is deprecated
    assert abs(item.x - 351234567) < 100 and abs(item.y + 1117654321) < 100 and item.z == 5.0
    local = mavlink2.MAVLink_mission_item_message(
        1, 1, 0, 1, 16, 0, 1, 0, 0, 0, 0, 1.5, -2.25, 0, 0
    )
    assert MissionItem.from_message(wire(local)).x == 15000
    assert xy_scale(2) == 1.0
    bad = mavlink2.MAVLink_mission_item_message(1, 1, 0, 3, 16, 0, 1, 0, 0, 0, 0, math.nan, 0, 0, 0)
    with pytest.raises(ValueError, match="finite"):
        MissionItem.from_message(wire(bad))


items_strategy = st.builds(
    MissionItem,
    seq=st.integers(0, 65535),
    frame=st.integers(0, 255),
    command=st.integers(0, 65535),
    current=st.integers(0, 1),
    autocontinue=st.integers(0, 1),
    param1=st.floats(width=32, allow_nan=False),
    param2=st.floats(width=32, allow_nan=False),
    param3=st.floats(width=32, allow_nan=False),
    param4=st.floats(width=32, allow_nan=False),
    x=st.integers(-(2**31), 2**31 - 1),
    y=st.integers(-(2**31), 2**31 - 1),
    z=st.floats(width=32, allow_nan=False),
    mission_type=st.sampled_from([0, 1, 2]),
)


@given(items_strategy)
def test_item_int_round_trip_over_the_wire(item: MissionItem) -> None:
    assert MissionItem.from_message(wire(item.to_message(1, 1))) == item


# --- vehicle side: uploads ------------------------------------------------------------------


def test_upload_happy_path_swaps_in_and_reports_change() -> None:
    server = VehicleMissionServer()
    items = mission(3)
    first = server.handle(wire(count(3)), 0.0)
    req = only(first, "MISSION_REQUEST_INT")
    assert (req.target_system, req.target_component, req.seq, req.mission_type) == (*GCS, 0, 0)
    assert server.state is ServerState.RECEIVING
    server.handle(wire(item_msg(items[0])), 0.1)
    server.handle(wire(item_msg(items[1])), 0.2)
    assert server.mission == ()  # nothing swapped in before the last item
    reply = only(server.handle(wire(item_msg(items[2])), 0.3), "MISSION_ACK")
    assert (reply.type, reply.mission_type, reply.target_system) == (0, 0, 255)
    assert server.mission == tuple(items)
    assert server.mission_id == 1
    assert server.state is ServerState.IDLE
    [event] = server.pop_events()
    assert event.items == tuple(items) and event.mission_id == 1
    assert server.pop_events() == []


def test_out_of_order_item_is_dropped_and_expected_seq_requested_again() -> None:
    server = VehicleMissionServer()
    items = mission(3)
    server.handle(wire(count(3)), 0.0)
    req = only(server.handle(wire(item_msg(items[2])), 0.1), "MISSION_REQUEST_INT")
    assert req.seq == 0  # never an INVALID_SEQUENCE ack
    server.handle(wire(item_msg(items[0])), 0.2)
    # A resend of the last item means our request was lost: ask again at once.
    assert only(server.handle(wire(item_msg(items[0])), 0.3), "MISSION_REQUEST_INT").seq == 1
    assert only(server.handle(wire(item_msg(items[1])), 0.4), "MISSION_REQUEST_INT").seq == 2
    assert server.handle(wire(item_msg(items[0])), 0.5) == []  # an older duplicate: ignored


def test_upload_retries_then_cancels_leaving_mission_unchanged() -> None:
    server = VehicleMissionServer()
    upload(server, mission(2))
    old = server.mission
    server.handle(wire(count(3)), 10.0)
    server.handle(wire(item_msg(mission(3)[0])), 10.0)
    assert server.poll(11.4) == []
    t = 11.5
    for _ in range(5):
        assert only(server.poll(t), "MISSION_REQUEST_INT").seq == 1
        assert server.poll(t + 1.0) == []
        t += 1.5
    cancel = only(server.poll(t), "MISSION_ACK")
    assert cancel.type == MissionResult.OPERATION_CANCELLED
    assert server.mission == old and server.mission_id == 1
    assert server.state is ServerState.IDLE
    assert server.poll(t + 100) == []


def test_progress_resets_the_retry_budget() -> None:
    server = VehicleMissionServer(MissionServerSettings(max_retries=1))
    items = mission(3)
    server.handle(wire(count(3)), 0.0)
    assert only(server.poll(1.5), "MISSION_REQUEST_INT").seq == 0
    server.handle(wire(item_msg(items[0])), 2.0)
    assert only(server.poll(3.5), "MISSION_REQUEST_INT").seq == 1
    assert only(server.poll(5.0), "MISSION_ACK").type == MissionResult.OPERATION_CANCELLED


@pytest.mark.parametrize(
    ("change", "expected"),
    [
        ({"frame": 4}, MissionResult.UNSUPPORTED_FRAME),
        ({"command": 31000}, MissionResult.UNSUPPORTED),
        ({"z": math.nan}, MissionResult.INVALID_PARAM7),
        ({"param1": math.inf}, MissionResult.INVALID_PARAM1),
        ({"param4": -math.inf}, MissionResult.INVALID_PARAM4),
        ({"x": 91 * 10**7}, MissionResult.INVALID_PARAM5_X),
        ({"y": -181 * 10**7}, MissionResult.INVALID_PARAM6_Y),
    ],
)
def test_rejected_upload_leaves_mission_unchanged(change: dict[str, Any], expected: int) -> None:
    server = VehicleMissionServer()
    upload(server, mission(2))
    server.pop_events()
    items = mission(3)
    items[1] = MissionItem(**{**items[1].__dict__, **change})
    reply = upload(server, items, now=5.0)
    assert reply.type == expected
    assert server.mission == tuple(mission(2)) and server.mission_id == 1
    assert server.pop_events() == []


def test_nan_params_mean_unchanged_and_are_accepted() -> None:
    items = [MissionItem(**{**mission(1)[0].__dict__, "param4": math.nan})]
    assert BasicMissionValidator()(items) == MissionResult.ACCEPTED


def test_custom_validator_is_used() -> None:
    server = VehicleMissionServer(validator=lambda items: MissionResult.DENIED)
    assert upload(server, mission(2)).type == MissionResult.DENIED
    assert server.mission == ()


def test_count_zero_clears() -> None:
    server = VehicleMissionServer()
    upload(server, mission(2))
    reply = only(server.handle(wire(count(0)), 1.0), "MISSION_ACK")
    assert reply.type == MissionResult.ACCEPTED
    assert server.mission == () and server.mission_id == 2
    assert [e.items for e in server.pop_events()] == [tuple(mission(2)), ()]


def test_too_many_items_is_no_space() -> None:
    server = VehicleMissionServer(MissionServerSettings(max_items=5))
    assert only(server.handle(wire(count(6)), 0.0), "MISSION_ACK").type == MissionResult.NO_SPACE
    assert server.state is ServerState.IDLE


@pytest.mark.parametrize("mission_type", [1, 2, 255])
def test_other_mission_types_are_unsupported_for_upload(mission_type: int) -> None:
    server = VehicleMissionServer()
    reply = only(server.handle(wire(count(2, mission_type)), 0.0), "MISSION_ACK")
    assert (reply.type, reply.mission_type) == (MissionResult.UNSUPPORTED, mission_type)


def test_new_count_from_same_gcs_restarts_other_gcs_is_denied() -> None:
    server = VehicleMissionServer()
    server.handle(wire(count(3)), 0.0)
    server.handle(wire(item_msg(mission(3)[0])), 0.1)
    denied = only(server.handle(wire(count(1), OTHER_GCS), 0.2), "MISSION_ACK")
    assert (denied.type, denied.target_system) == (MissionResult.DENIED, OTHER_GCS[0])
    cleared = only(
        server.handle(wire(mavlink2.MAVLink_mission_clear_all_message(1, 1, 0), OTHER_GCS), 0.2),
        "MISSION_ACK",
    )
    assert cleared.type == MissionResult.DENIED
    assert only(server.handle(wire(count(2)), 0.3), "MISSION_REQUEST_INT").seq == 0
    assert upload(server, mission(2)).type == MissionResult.ACCEPTED


def test_items_from_another_gcs_or_mission_type_are_ignored() -> None:
    server = VehicleMissionServer()
    server.handle(wire(count(2)), 0.0)
    assert server.handle(wire(item_msg(mission(2)[0]), OTHER_GCS), 0.1) == []
    fence_item = MissionItem(**{**mission(1)[0].__dict__, "mission_type": 1})
    assert server.handle(wire(item_msg(fence_item)), 0.1) == []
    assert server.handle(wire(item_msg(mission(2)[0])), 0.1)[0].seq == 1


def test_lost_final_ack_is_repeated_when_the_gcs_resends_the_last_item() -> None:
    server = VehicleMissionServer()
    items = mission(2)
    upload(server, items)
    again = only(server.handle(wire(item_msg(items[1])), 2.0), "MISSION_ACK")
    assert again.type == MissionResult.ACCEPTED and server.mission_id == 1
    assert server.handle(wire(item_msg(items[1]), OTHER_GCS), 2.0) == []
    rejected = mission(2)
    rejected[1] = MissionItem(**{**rejected[1].__dict__, "frame": 4})
    upload(server, rejected, now=3.0)
    assert server.handle(wire(item_msg(rejected[1])), 4.0)[0].type == 2


def test_item_without_upload_is_ignored() -> None:
    assert VehicleMissionServer().handle(wire(item_msg(mission(1)[0])), 0.0) == []


def test_gcs_cancel_ends_upload() -> None:
    server = VehicleMissionServer()
    server.handle(wire(count(2)), 0.0)
    assert server.handle(wire(ack(MissionResult.ACCEPTED)), 0.1) == []
    assert server.state is ServerState.RECEIVING  # only a cancel ends an upload
    server.handle(wire(ack(MissionResult.OPERATION_CANCELLED)), 0.1)
    assert server.state is ServerState.IDLE and server.poll(10.0) == []


def test_legacy_items_upload() -> None:
    server = VehicleMissionServer()
    server.handle(wire(count(1)), 0.0)
    legacy = mavlink2.MAVLink_mission_item_message(
        1, 1, 0, 3, 16, 1, 1, 0, 0, 0, 0, 35.3, -111.4, 0.0, 0
    )
    assert only(server.handle(wire(legacy), 0.1), "MISSION_ACK").type == 0
    assert abs(server.mission[0].x - 353000000) < 100
    assert abs(server.mission[0].y + 1114000000) < 100
    server.handle(wire(count(1)), 1.0)
    bad = mavlink2.MAVLink_mission_item_message(
        1, 1, 0, 3, 16, 1, 1, 0, 0, 0, 0, math.inf, 0.0, 0.0, 0
    )
    assert only(server.handle(wire(bad), 1.1), "MISSION_ACK").type == MissionResult.INVALID
    assert server.mission_id == 1


@pytest.mark.parametrize("target", [(2, 1), (1, 5)])
def test_messages_for_another_system_or_component_are_ignored(target: tuple[int, int]) -> None:
    server = VehicleMissionServer()
    assert server.handle(wire(count(1, target=target)), 0.0) == []
    assert server.handle(wire(mavlink2.MAVLink_mission_request_list_message(*target, 0)), 0) == []
    assert server.state is ServerState.IDLE


def test_broadcast_target_is_accepted() -> None:
    server = VehicleMissionServer()
    assert only(server.handle(wire(count(1, target=(0, 0))), 0.0), "MISSION_REQUEST_INT")


def test_unrelated_messages_are_ignored() -> None:
    hb = mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)
    assert VehicleMissionServer().handle(wire(hb), 0.0) == []


def test_load_validates() -> None:
    server = VehicleMissionServer()
    assert server.load(mission(2)) == MissionResult.ACCEPTED and server.mission_id == 1
    bad = [MissionItem(seq=0, frame=4, command=16)]
    assert server.load(bad) == MissionResult.UNSUPPORTED_FRAME and server.mission_id == 1


# --- vehicle side: downloads and clear ------------------------------------------------------


def request_list(mission_type: int = 0) -> Any:
    return mavlink2.MAVLink_mission_request_list_message(1, 1, mission_type)


def test_download_in_any_order_and_legacy_request() -> None:
    server = VehicleMissionServer()
    upload(server, mission(3))
    reply = only(server.handle(wire(request_list()), 1.0), "MISSION_COUNT")
    assert (reply.count, reply.mission_type, reply.target_system) == (3, 0, 255)
    assert server.state is ServerState.SENDING
    for seq in (2, 0, 1, 1):
        got = only(server.handle(wire(request_int(seq)), 1.1), "MISSION_ITEM_INT")
        assert MissionItem.from_message(wire(got, VEHICLE)) == mission(3)[seq]
    legacy = mavlink2.MAVLink_mission_request_message(1, 1, 0, 0)
    assert only(server.handle(wire(legacy), 1.2), "MISSION_ITEM_INT").seq == 0
    bad = only(server.handle(wire(request_int(3)), 1.3), "MISSION_ACK")
    assert bad.type == MissionResult.INVALID_SEQUENCE
    assert server.handle(wire(ack(0)), 1.4) == []
    assert server.state is ServerState.IDLE


def test_download_serves_its_snapshot_while_another_gcs_uploads() -> None:
    server = VehicleMissionServer()
    upload(server, mission(2))
    server.handle(wire(request_list()), 1.0)
    upload(server, mission(4, lat0_deg=10.0), src=OTHER_GCS, now=1.1)
    got = only(server.handle(wire(request_int(1)), 1.2), "MISSION_ITEM_INT")
    assert got.x == mission(2)[1].x
    assert server.poll(11.3) == [] and server.state is ServerState.IDLE  # stale download dropped
    assert (
        only(server.handle(wire(request_int(3)), 12.0), "MISSION_ITEM_INT").x
        == mission(4, lat0_deg=10.0)[3].x
    )


def test_request_list_cancels_the_same_gcs_upload() -> None:
    server = VehicleMissionServer()
    upload(server, mission(1))
    server.handle(wire(count(2)), 1.0)
    assert only(server.handle(wire(request_list()), 1.1), "MISSION_COUNT").count == 1
    assert server.state is ServerState.SENDING


@pytest.mark.parametrize("mission_type", [1, 2])
def test_download_of_unsupported_types_is_empty(mission_type: int) -> None:
    server = VehicleMissionServer()
    upload(server, mission(2))
    reply = only(server.handle(wire(request_list(mission_type)), 0.0), "MISSION_COUNT")
    assert (reply.count, reply.mission_type) == (0, mission_type)
    bad = only(server.handle(wire(request_int(0, mission_type)), 0.1), "MISSION_ACK")
    assert (bad.type, bad.mission_type) == (MissionResult.INVALID_SEQUENCE, mission_type)


@pytest.mark.parametrize(("mission_type", "result"), [(0, 0), (255, 0), (1, 3), (2, 3)])
def test_clear_all(mission_type: int, result: int) -> None:
    server = VehicleMissionServer()
    upload(server, mission(2))
    clear = mavlink2.MAVLink_mission_clear_all_message(1, 1, mission_type)
    reply = only(server.handle(wire(clear), 1.0), "MISSION_ACK")
    assert (reply.type, reply.mission_type) == (result, mission_type)
    assert (server.mission == ()) == (result == 0)
    assert server.mission_id == (2 if result == 0 else 1)
    assert only(server.handle(wire(clear), 1.0), "MISSION_ACK").type == result
    assert server.mission_id == (2 if result == 0 else 1)  # clearing nothing is no change


@pytest.mark.parametrize(
    "kwargs",
    [
        {"system_id": 0},
        {"request_timeout_s": 0.0},
        {"download_timeout_s": math.nan},
        {"max_retries": -1},
        {"max_items": 0},
    ],
)
def test_server_settings_are_validated(kwargs: dict[str, Any]) -> None:
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        MissionServerSettings(**kwargs)


# --- ground side ----------------------------------------------------------------------------


def from_vehicle(msg: Any) -> Any:
    return wire(msg, VEHICLE)


def to_gcs_request(seq: int, mission_type: int = 0) -> Any:
    return from_vehicle(request_int(seq, mission_type, target=GCS))


def test_client_upload_answers_requests_in_any_order() -> None:
    client = GroundMissionClient()
    items = mission(3)
    first = only(client.start_upload(items, 0.0), "MISSION_COUNT")
    assert (first.target_system, first.target_component, first.count) == (1, 1, 3)
    assert client.state is ClientState.UPLOADING and client.progress == (0, 3)
    for seq in (0, 2, 1, 1):
        out = only(client.handle(to_gcs_request(seq), 0.1), "MISSION_ITEM_INT")
        assert out.seq == seq and out.target_system == 1
    legacy = from_vehicle(mavlink2.MAVLink_mission_request_message(*GCS, 0, 0))
    assert only(client.handle(legacy, 0.2), "MISSION_ITEM_INT").seq == 0
    assert client.progress == (2, 3)
    assert client.handle(from_vehicle(ack(0, target=GCS)), 0.3) == []
    assert client.result is not None and client.result.ok
    assert client.result.items == tuple(items) and client.progress == (3, 3)
    assert not client.busy


def test_client_upload_renumbers_and_ignores_early_accept() -> None:
    client = GroundMissionClient()
    items = [MissionItem.waypoint(7, 1.0, 2.0), MissionItem.waypoint(7, 1.0, 2.0)]
    client.start_upload(items, 0.0)
    assert client.handle(from_vehicle(ack(0, target=GCS)), 0.1) == []  # stale: no item sent yet
    assert client.busy
    assert only(client.handle(to_gcs_request(1), 0.2), "MISSION_ITEM_INT").seq == 1


def test_client_upload_resends_count_then_last_item_then_times_out() -> None:
    client = GroundMissionClient(MissionClientSettings(max_retries=2))
    client.start_upload(mission(2), 0.0)
    assert client.poll(1.4) == []
    assert only(client.poll(1.5), "MISSION_COUNT").count == 2
    client.handle(to_gcs_request(0), 2.0)
    assert client.poll(3.4) == []
    assert only(client.poll(3.5), "MISSION_ITEM_INT").seq == 0
    assert only(client.poll(5.0), "MISSION_ITEM_INT").seq == 0
    cancel = only(client.poll(6.5), "MISSION_ACK")
    assert cancel.type == MissionResult.OPERATION_CANCELLED
    assert client.result is not None and client.result.error == "timeout"
    assert client.result.operation == "upload" and not client.result.ok
    assert client.poll(100.0) == []


def test_client_upload_error_ack_names_the_result() -> None:
    client = GroundMissionClient()
    client.start_upload(mission(2), 0.0)
    client.handle(from_vehicle(ack(MissionResult.UNSUPPORTED_FRAME, target=GCS)), 0.1)
    assert client.result is not None
    assert client.result.error == "MAV_MISSION_UNSUPPORTED_FRAME"


def test_client_empty_upload_completes_on_accept() -> None:
    client = GroundMissionClient()
    client.start_upload([], 0.0)
    client.handle(from_vehicle(ack(0, target=GCS)), 0.1)
    assert client.result is not None and client.result.ok and client.result.items == ()


def test_client_download() -> None:
    client = GroundMissionClient()
    items = mission(2)
    assert only(client.start_download(0.0), "MISSION_REQUEST_LIST").mission_type == 0
    assert client.state is ClientState.AWAITING_COUNT
    assert only(client.poll(1.5), "MISSION_REQUEST_LIST")
    req = only(client.handle(from_vehicle(count(2, target=GCS)), 2.0), "MISSION_REQUEST_INT")
    assert req.seq == 0 and client.state is ClientState.DOWNLOADING
    assert client.handle(from_vehicle(count(2, target=GCS)), 2.0) == []  # duplicate count
    assert client.handle(from_vehicle(item_msg(items[1], GCS)), 2.1) == []  # out of order
    assert only(client.poll(3.5), "MISSION_REQUEST_INT").seq == 0
    assert (
        only(client.handle(from_vehicle(item_msg(items[0], GCS)), 3.6), "MISSION_REQUEST_INT").seq
        == 1
    )
    assert client.progress == (1, 2)
    done = only(client.handle(from_vehicle(item_msg(items[1], GCS)), 3.7), "MISSION_ACK")
    assert done.type == MissionResult.ACCEPTED and done.target_system == 1
    assert client.result is not None and client.result.items == tuple(items)
    assert client.result.operation == "download"


def test_client_download_of_empty_mission_and_errors() -> None:
    client = GroundMissionClient()
    client.start_download(0.0)
    assert only(client.handle(from_vehicle(count(0, target=GCS)), 0.1), "MISSION_ACK")
    assert client.result is not None and client.result.ok and client.result.items == ()
    client.start_download(1.0)
    client.handle(from_vehicle(count(1, target=GCS)), 1.1)
    client.handle(from_vehicle(ack(MissionResult.INVALID_SEQUENCE, target=GCS)), 1.2)
    assert client.result is not None and client.result.error == "MAV_MISSION_INVALID_SEQUENCE"
    client.start_download(2.0)
    for t in (3.5, 5.0, 6.5, 8.0, 9.5):
        assert client.poll(t)
    assert client.poll(11.0) == [] and client.result is not None
    assert client.result.error == "timeout"


def test_client_clear() -> None:
    client = GroundMissionClient()
    assert only(client.start_clear(0.0), "MISSION_CLEAR_ALL")
    assert only(client.poll(1.5), "MISSION_CLEAR_ALL")
    client.handle(from_vehicle(ack(0, target=GCS)), 1.6)
    assert client.result is not None and client.result.ok and client.result.operation == "clear"


def test_client_ignores_foreign_messages() -> None:
    client = GroundMissionClient()
    assert client.handle(to_gcs_request(0), 0.0) == []  # idle
    client.start_upload(mission(1), 0.0)
    assert client.handle(wire(request_int(0, target=GCS), (2, 1)), 0.1) == []  # another vehicle
    assert client.handle(from_vehicle(request_int(0, target=(200, 1))), 0.1) == []  # for another
    assert client.handle(to_gcs_request(0, mission_type=1), 0.1) == []  # another type
    assert client.handle(to_gcs_request(5), 0.1) == []  # beyond the mission
    assert client.busy


def test_client_refuses_a_second_transfer() -> None:
    client = GroundMissionClient()
    client.start_download(0.0)
    with pytest.raises(MissionProtocolError, match="download"):
        client.start_upload(mission(1), 0.0)


def test_client_settings_are_validated() -> None:
    with pytest.raises(ValueError, match="timeout_s"):
        MissionClientSettings(timeout_s=-1.0)
    with pytest.raises(ValueError, match="target_system"):
        MissionClientSettings(target_system=0)


# --- end to end over a lossy link -----------------------------------------------------------


def settle(server: VehicleMissionServer, now: float) -> None:
    """Let the vehicle's own timers run out with nobody listening."""
    for step in range(400):
        server.poll(now + 0.05 * step)


def test_clean_link_upload_download_clear() -> None:
    link, client, server = LossyLink(seed=1), GroundMissionClient(), VehicleMissionServer()
    items = mission(5)
    now = link.run_until_idle(client, server, client.start_upload(items, 0.0), 0.0)
    assert client.result is not None and client.result.ok
    assert server.mission == tuple(items)
    now = link.run_until_idle(client, server, client.start_download(now), now)
    assert client.result is not None and client.result.items == tuple(items)
    assert server.state is ServerState.IDLE  # the final ACK ended the download
    link.run_until_idle(client, server, client.start_clear(now), now)
    assert client.result is not None and client.result.ok and server.mission == ()


@pytest.mark.parametrize("seed", range(100))
def test_lossy_upload_completes_or_fails_cleanly(seed: int) -> None:
    link = LossyLink(seed, loss=0.3, duplicate=0.1, max_delay_s=0.3)
    client, server = GroundMissionClient(), VehicleMissionServer()
    server.load(mission(3, lat0_deg=20.0))
    old, new = server.mission, tuple(mission(12))
    now = link.run_until_idle(client, server, client.start_upload(list(new), 0.0), 0.0)
    settle(server, now)
    assert client.result is not None
    if client.result.ok:
        assert server.mission == new and server.mission_id == 2
    else:
        # Either the upload never completed, or only the vehicle's final ACK (and every repeat
        # of it) was lost: the two-generals case. Never a partial or mixed mission.
        assert client.result.error in ("timeout", "MAV_MISSION_OPERATION_CANCELLED")
        assert server.mission in (old, new)
    assert server.state is not ServerState.RECEIVING


@pytest.mark.parametrize("seed", range(100))
def test_lossy_download_completes_or_fails_cleanly(seed: int) -> None:
    link = LossyLink(seed, loss=0.3, duplicate=0.1, max_delay_s=0.3)
    client, server = GroundMissionClient(), VehicleMissionServer()
    server.load(mission(12))
    link.run_until_idle(client, server, client.start_download(0.0), 0.0)
    assert client.result is not None
    if client.result.ok:
        assert client.result.items == server.mission
    else:
        assert client.result.error == "timeout"
    assert server.mission_id == 1


@pytest.mark.parametrize(("retries", "min_uploads", "min_downloads"), [(5, 36, 30), (10, 40, 40)])
def test_most_lossy_transfers_complete(retries: int, min_uploads: int, min_downloads: int) -> None:
    """At 30 % loss each way the spec's 5 retries lose ~1 download in 7 (each item gets 6
    round trips of p = 0.49); uploads fare better because both ends retransmit. A GCS on a
    lossy radio should raise ``max_retries``: with 10 everything completes."""
    uploads = downloads = 0
    for seed in range(40):
        link = LossyLink(1000 + seed, loss=0.3, duplicate=0.1, max_delay_s=0.3)
        client = GroundMissionClient(MissionClientSettings(max_retries=retries))
        server = VehicleMissionServer(MissionServerSettings(max_retries=retries))
        now = link.run_until_idle(client, server, client.start_upload(mission(10), 0.0), 0.0)
        uploads += client.result is not None and client.result.ok
        server.load(mission(10))
        link.run_until_idle(client, server, client.start_download(now), now)
        result = client.result
        downloads += result is not None and result.ok and result.items == tuple(mission(10))
    assert uploads >= min_uploads and downloads >= min_downloads, (uploads, downloads)


def test_dead_link_fails_with_timeout_and_mission_intact() -> None:
    link = LossyLink(seed=3, loss=1.0)
    client, server = GroundMissionClient(), VehicleMissionServer()
    server.load(mission(2))
    link.run_until_idle(client, server, client.start_upload(mission(4), 0.0), 0.0)
    assert client.result is not None and client.result.error == "timeout"
    assert server.mission == tuple(mission(2))


# --- protocols.mavlink helpers the mission and command handlers rely on --------------------


def test_heartbeat_identifies_a_generic_ground_rover() -> None:
    hb = wire(heartbeat(RoverMode.AUTO, armed=True, system_status=MavState.ACTIVE), VEHICLE)
    assert (hb.type, hb.autopilot, hb.custom_mode, hb.system_status) == (10, 0, 10, 4)
    assert hb.base_mode == 1 | 128
    assert wire(heartbeat(RoverMode.HOLD, False, 3), VEHICLE).base_mode == 1
    with pytest.raises(ValueError, match="system_status"):
        heartbeat(RoverMode.HOLD, False, 9)


def test_command_ack_goes_back_to_the_sender() -> None:
    cmd = wire(mavlink2.MAVLink_command_long_message(1, 0, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    reply = wire(command_ack(cmd, 0), VEHICLE)
    assert (reply.command, reply.result, reply.target_system, reply.target_component) == (
        400,
        0,
        *GCS,
    )
    assert addressed_to(cmd, 1, 1) and not addressed_to(cmd, 2, 1)


@pytest.mark.parametrize(
    ("params", "mode"),
    [
        ((1, 10, 0), RoverMode.AUTO),  # MAVProxy `mode auto`
        ((1, 4, 0), RoverMode.HOLD),  # MAVProxy `mode hold`
        ((1, 0, 0), RoverMode.MANUAL),
        ((129, 4, 4), RoverMode.AUTO),  # MAVSDK start mission (armed base mode)
        ((1, 4, 3), RoverMode.HOLD),  # MAVSDK hold / pause
        ((1, 4, 5), RoverMode.RTL),
        ((1, 4, 2), None),  # PX4 takeoff: no rover equivalent
        ((1, 2, 0), None),  # no Rover mode 2
        ((0, 10, 0), None),  # no custom-mode flag
        ((1, math.nan, 0), None),
    ],
)
def test_do_set_mode_decoding(params: tuple[float, float, float], mode: RoverMode | None) -> None:
    assert decode_do_set_mode(*params) == mode


def test_mission_result_names() -> None:
    assert mission_result_name(2) == "MAV_MISSION_UNSUPPORTED_FRAME"
    assert mission_result_name(99) == "MAV_MISSION_RESULT(99)"


def test_rover_modes_are_ardupilots_numbers() -> None:
    """RoverMode restates ArduPilot's custom modes (not in the common dialect): check them
    against pymavlink's own table, which MAVProxy uses to name them."""
    from pymavlink import mavutil

    for mode in RoverMode:
        assert mavutil.mode_mapping_rover[mode.value] == mode.name
