"""The O3D201 session survives idle time (issue 14, item 3), on a virtual clock shared by camera and driver.

The fake drops a synchronous request that waited ``sync_wait_s`` (10 s) for a trigger, and a
heartbeat client that stayed silent ``heartbeat_timeout_s``, as the camera does. The driver
must keep the session alive (heartbeat) and answer the first trigger after any idle time.
"""

from drivers import tagging
from drivers.clock import VirtualClock
from drivers.o3d201 import O3D201Camera
from drivers.o3d201.fake import FakeO3D201

S = 1_000_000_000


def idle(clock: VirtualClock, fake: FakeO3D201, cam: O3D201Camera, seconds: float, step_s: float = 0.5) -> None:
    """Let ``seconds`` of camera time pass, waiting for each heartbeat the driver owes on the way."""
    t_end = clock.monotonic_ns() + int(seconds * S)
    while clock.monotonic_ns() < t_end:
        before = cam.heartbeats_sent
        due = clock.monotonic_ns() + int(step_s * S)
        clock.advance(int(step_s * S))
        # a heartbeat falls due every heartbeat_s: wait for it to reach the camera before time moves on
        if (due // int(cam.heartbeat_s * S)) != ((due - int(step_s * S)) // int(cam.heartbeat_s * S)):
            assert fake.wait_heartbeats(fake.heartbeats + 1, 10.0) or cam.heartbeats_sent > before


def test_first_trigger_after_15_s_idle_is_answered_and_session_kept():
    clock = VirtualClock(start_ns=100 * S)
    with FakeO3D201(clock=clock, heartbeat_timeout_s=10.0, sync_wait_s=10.0) as fake:
        with O3D201Camera("127.0.0.1", fake.xmlrpc_port, fake.data_port, timeout_s=2.0, heartbeat_s=5.0,
                          clock=clock) as cam:
            cam.configure(trigger_mode="software")
            cam.arm()
            for want in (0, 1):
                cam.trigger()
                assert tagging.decode_tof(cam.grab().amplitude)[0] == want
            # idle: the request posted after trigger 1 waits; the camera gives up on it after 10 s
            idle(clock, fake, cam, 15.0)
            with fake._cond:
                assert fake._cond.wait_for(lambda: fake.sync_expired >= 1, 10.0)
            assert not fake.client_dropped.is_set()  # the heartbeat kept the session
            cam.trigger()
            assert tagging.decode_tof(cam.grab(timeout_s=2.0).amplitude)[0] == 2
            assert cam.reposts == 1
            cam.trigger()  # and the next, without idle, is served from the usual posted request
            assert tagging.decode_tof(cam.grab(timeout_s=2.0).amplitude)[0] == 3
            assert cam.reposts == 1


def test_short_idle_does_not_repost():
    clock = VirtualClock(start_ns=100 * S)
    with FakeO3D201(clock=clock, heartbeat_timeout_s=10.0) as fake:
        with O3D201Camera("127.0.0.1", fake.xmlrpc_port, fake.data_port, heartbeat_s=5.0, clock=clock) as cam:
            cam.configure(trigger_mode="software")
            cam.arm()
            cam.trigger()
            cam.grab()
            idle(clock, fake, cam, 3.0)
            cam.trigger()
            assert tagging.decode_tof(cam.grab(timeout_s=2.0).amplitude)[0] == 1
            assert cam.reposts == 0 and fake.sync_expired == 0
