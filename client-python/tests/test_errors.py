"""Server errors surface as ServerError with the protocol's code (protocol/README.md section 10),
and the session goes on; a token-protected server."""
from __future__ import annotations

import pytest

from apbr_client import ERROR_CODES, ServerError, Session
from conftest import TOKEN
from support import QUICK_QUALITY


def expect_error(code: str, call, *args, **kwargs) -> ServerError:
    with pytest.raises(ServerError) as caught:
        call(*args, **kwargs)
    error = caught.value
    assert error.code == code, str(error)
    assert error.code in ERROR_CODES and error.message and not error.fatal
    return error


def test_a_step_beyond_the_dataset_is_out_of_range_and_the_session_goes_on(connect):
    s = connect()
    s.quality(**QUICK_QUALITY)
    s.open("sample")
    error = expect_error("out_of_range", s.step, 2)
    assert isinstance(error.request_id, int)
    assert s.time_state["step"] == 0  # the failed change is not kept
    assert s.still_frame().header.step == 0


def test_an_unknown_dataset_is_unknown_dataset(connect):
    s = connect()
    expect_error("unknown_dataset", s.open, "no-such-dataset")
    assert s.open("sample")["dataset"] == "sample"


def test_an_impossible_camera_is_bad_value_and_the_camera_is_kept(connect):
    s = connect()
    s.open("sample")
    before = s.camera_state
    expect_error("bad_value", s.camera, eye=before["target"])
    assert s.camera_state == before


def test_a_parameter_outside_its_range_is_out_of_range_for_the_server_and_the_schema(connect, schema):
    s = connect(check_sent=False)
    s.open("sample")
    for call, kwargs in ((s.camera, {"fov_y_deg": 200}), (s.render, {"lr": 0})):
        expect_error("out_of_range", call, **kwargs)
        bad = next(text for text in reversed(schema.sent) if '"type":"ping"' not in text)
        assert schema.check("client_message", bad) is not None, bad


def test_an_unknown_preset_or_field_is_bad_value(connect):
    s = connect()
    s.open("sample")
    expect_error("bad_value", s.tf, "rbc", "no-such-preset")
    expect_error("bad_value", s.tf, "no-such-field", "rbc")
    expect_error("bad_value", s.histogram, "no-such-field")


def test_a_view_change_before_open_is_not_open(connect):
    s = connect()
    expect_error("not_open", s.camera, eye=[1, 2, 3], target=[0, 0, 0])
    expect_error("not_open", s.step, 1)


def test_a_frame_the_budget_cannot_hold_is_budget_exceeded_from_frame(start_server, schema):
    # 1 MiB per session holds no 1024 x 1024 float accumulation buffer: the server refuses the
    # frame with budget_exceeded and sends none (section 5.7); frame() raises it.
    server = start_server(options={"--session-budget-mb": "1"})
    with Session(server.url, viewport=(2048, 2048), timeout=30, on_send=schema.on_send) as s:
        s.open("sample")
        error = expect_error("budget_exceeded", s.frame)
        assert "budget" in error.message


def test_a_token_protected_server_refuses_a_session_without_the_token(start_server, schema):
    server = start_server(token=TOKEN)
    for token in (None, "not-the-token-at-all-0123456789"):
        with pytest.raises(ServerError) as caught:
            with Session(server.url, token=token, timeout=30, on_send=schema.on_send):
                pass
        assert caught.value.code == "unauthorized" and caught.value.fatal


def test_a_token_protected_server_serves_a_session_with_the_token(start_server, schema):
    server = start_server(token=TOKEN)
    with Session(server.url, token=TOKEN, viewport=(64, 64), on_send=schema.on_send) as s:
        s.quality(**QUICK_QUALITY)
        s.open("sample")
        assert s.still_frame().header.still
