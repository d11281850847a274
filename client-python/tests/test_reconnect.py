"""A session outlives a server restart: it connects again and restores its state (protocol/README.md
section 4: hello, open, then camera, transfer functions, time and render settings)."""
from __future__ import annotations

import numpy as np
import pytest

from apbr_client import Session, SessionClosed
from support import CAMERA, EXACT_RENDER


def test_the_session_reconnects_after_a_restart_and_shows_the_same_view(start_server, schema):
    first = start_server()
    with Session(first.url, viewport=(64, 48), on_send=schema.on_send, reconnect_timeout=60) as s:
        s.render(codec="png", **EXACT_RENDER)
        s.open("blobs")
        s.tf("density", "grey-ramp")
        s.camera(CAMERA)
        s.step(1)
        before = s.still_frame()
        first.stop()
        # The same port again: the session's URL names it.
        second = start_server(port=first.port)
        after = s.still_frame()
        assert s.connections == 2
        assert after.header.step == 1 and after.header.codec == "png"
        # Deterministic settings: the restored session renders the very same image.
        assert np.array_equal(after.image, before.image)
        assert s.stats()["step"] == 1
        second.stop()


def test_without_auto_reconnect_a_lost_connection_raises_session_closed(start_server, schema):
    server = start_server()
    with Session(server.url, viewport=(64, 48), auto_reconnect=False, on_send=schema.on_send) as s:
        s.open("sample")
        server.stop()
        with pytest.raises(SessionClosed):
            for _ in range(10):  # frames received before the stop come first
                s.frame(timeout=10)
