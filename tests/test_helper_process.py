"""HelperProcess on a real child process that listens, then fails: its exit is read, not hung on."""
from __future__ import annotations

import threading

from kinect_mocap.capture import helper_process as hp


def test_a_helper_that_fails_after_listening_reports_its_error_line(tmp_path):
    helper = tmp_path / hp.HELPER_NAME
    helper.write_text("#!/bin/sh\necho 'LISTENING 127.0.0.1 45678'\n"
                      "echo 'kinect-mocap-helper: error: the sensor went away' >&2\nexit 8\n")
    helper.chmod(0o755)
    proc = hp.HelperProcess(helper=helper, device="any")
    assert proc.start() == 45678
    got = {}
    waiter = threading.Thread(target=lambda: got.setdefault("code", proc.wait(10)), daemon=True)
    waiter.start()
    waiter.join(15)
    assert not waiter.is_alive(), "wait() deadlocked reading the helper's last error line"
    assert got["code"] == hp.EXIT_RUNTIME
    assert proc.state == hp.EXITED and "the sensor went away" in proc.message
