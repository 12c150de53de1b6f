"""``O3D201Camera``: the device API the daemon uses (open, configure, arm, trigger, grab, reconnect, close)."""

from __future__ import annotations

import socket
import threading
import time

from collections.abc import Callable

from drivers.clock import REAL_CLOCK, Clock
from drivers.errors import DeviceDisconnected, DeviceError, DeviceRefused, DeviceTimeout, ProtocolError
from drivers.frames import Identity, ToFFrame
from drivers.o3d201 import protocol as p
from drivers.base import DeviceContext
from drivers.o3d201.transport import ImageChannel, XmlRpcLink

_SETTINGS = ("modulation_frequency", "integration_time_us", "integration_time2_us", "trigger_mode",
             "median_filter", "mean_filter", "sampling_mode", "inter_frame_mute_ms")
# Firmware whose MDAXMLSetWorkingMode answers a non-zero status although the server starts.
_WORKING_MODE_STATUS_BUG = {"4041"}
_QUICK_REOPEN_S = 0.3
# The camera answers a synchronous request only within a bounded wait (the fake models 10 s;
# the real bound is not public): a request older than this is posted afresh before a trigger.
POST_MAX_AGE_S = 5.0


def local_ip_towards(host: str, port: int) -> str:
    """The local address the OS would use to reach ``host`` (no packet is sent)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.connect((host, port))
            return s.getsockname()[0]
        except OSError:
            return "0.0.0.0"


class O3D201Camera(DeviceContext):
    """One ifm O3D201 on Ethernet.

    ``data_port=None`` asks the camera for its image port (``MDAXMLGetTCPPortCP``).
    A heartbeat thread calls ``MDAXMLHeartbeat`` every ``heartbeat_s`` while open
    (``heartbeat_s=0`` connects without the heartbeat mechanism), so an idle session
    stays connected. A synchronous request posted longer than ``post_max_age_s`` ago
    (the daemon sat idle) is posted afresh before the next software trigger, so the
    first trigger after any idle time is answered. ``clock`` measures both (tests
    pass a virtual one).
    """

    def __init__(self, host: str, xmlrpc_port: int = 8080, data_port: int | None = 50002, timeout_s: float = 2.0,
                 name: str = "", heartbeat_s: float = 5.0, reconnect_attempts: int = 5,
                 post_max_age_s: float = POST_MAX_AGE_S, clock: Clock | None = None):
        self.host, self.xmlrpc_port, self.data_port = host, xmlrpc_port, data_port
        self.timeout_s = timeout_s
        self.name = name or f"o3d201@{host}"
        self.heartbeat_s = heartbeat_s
        self.reconnect_attempts = reconnect_attempts
        self.post_max_age_s = post_max_age_s
        self.clock = clock or REAL_CLOCK
        self._posted_ns = 0
        self.reposts = 0  # stale requests replaced before a trigger
        self.settings: dict[str, object] = {
            "modulation_frequency": 0, "integration_time_us": 500, "integration_time2_us": 2000,
            "trigger_mode": "software", "median_filter": False, "mean_filter": False,
            "sampling_mode": 0, "inter_frame_mute_ms": 20}
        self._configured = False
        self._armed = False
        self._posted = False
        self._rpc: XmlRpcLink | None = None
        self._img: ImageChannel | None = None
        self._identity: Identity | None = None
        self._client_ip = ""
        self._hb_stop = threading.Event()
        self._hb_thread: threading.Thread | None = None
        self.heartbeats_sent = 0
        self.last_heartbeat_error: DeviceError | None = None

    # ------------------------------------------------------------ lifecycle

    def open(self) -> None:
        if self._rpc is not None:
            return
        rpc = XmlRpcLink(self.host, self.xmlrpc_port, self.timeout_s, device=self.name)
        try:
            self._client_ip = local_ip_towards(self.host, self.xmlrpc_port)
            firmware, device_type = p.parse_connect_reply(
                rpc.call("MDAXMLConnectCP", self._client_ip, 1 if self.heartbeat_s > 0 else 0))
            self._identity = Identity(kind="o3d201", model=device_type, firmware=firmware,
                                      extra={"host": self.host, "xmlrpc_port": self.xmlrpc_port})
            try:
                rpc.call("MDAXMLSetWorkingMode", 1)
            except DeviceRefused:
                if firmware not in _WORKING_MODE_STATUS_BUG:
                    raise
            port = self.data_port
            if port is None:
                port = p.parse_int_reply("MDAXMLGetTCPPortCP", rpc.call("MDAXMLGetTCPPortCP"))
            self._img = ImageChannel(self.host, port, self.timeout_s, device=self.name)
            self._active_data_port = port
        except BaseException:
            if self._img is not None:
                self._img.close(quit=False)
                self._img = None
            rpc.close()
            raise
        self._rpc = rpc
        self._posted = False
        if not self._configured:
            try:  # until configure(), the driver's view of the mode is the camera's own
                self.read_settings()
            except DeviceError:
                self.close()
                raise
        if self.heartbeat_s > 0:
            self._hb_stop = threading.Event()
            self._hb_thread = threading.Thread(target=self._heartbeat_loop, name=f"{self.name}-heartbeat", daemon=True)
            self._hb_thread.start()

    def close(self) -> None:
        """Idempotent: ``q`` on the image channel, ``MDAXMLDisconnectCP``, stop the heartbeat."""
        self._hb_stop.set()
        if self._hb_thread is not None:
            self._hb_thread.join(timeout=self.timeout_s + 1)
            self._hb_thread = None
        if self._img is not None:
            self._img.close(quit=True)
            self._img = None
        if self._rpc is not None:
            try:
                self._rpc.call("MDAXMLDisconnectCP", self._client_ip)
            except DeviceError:
                pass
            self._rpc.close()
            self._rpc = None
        self._posted = False

    def _reopen(self) -> Callable[[], None]:
        """A reconnect re-applies the settings and re-arms, as they were."""
        armed, configured = self._armed, self._configured

        def attempt() -> None:
            self.open()
            if configured:
                self._apply(self.settings)
            if armed:
                self.arm()

        return attempt

    @property
    def is_open(self) -> bool:
        return self._rpc is not None

    # ------------------------------------------------------------ identity and settings

    def identity(self) -> Identity:
        if self._identity is None:
            raise DeviceDisconnected("not open", device=self.name)
        return self._identity

    @property
    def modulation_frequency(self) -> int:
        """The index (0..3) this camera runs on; rigs side by side need different ones."""
        return int(self.settings["modulation_frequency"])

    def read_settings(self) -> dict[str, object]:
        """Read the camera's current settings into ``self.settings`` (so a later configure() keeps them)."""
        rpc = self._need_rpc()
        fe = p.FrontendData.from_reply(rpc.call("MDAXMLGetFrontendData"))
        got = rpc.call("MDAXMLGetTrigger")
        mode = p.parse_int_reply("MDAXMLGetTrigger", got, 1)
        self.settings.update(
            modulation_frequency=fe.modulation_frequency, sampling_mode=fe.sampling_mode,
            integration_time_us=fe.integration_time_us, integration_time2_us=fe.integration_time2_us,
            inter_frame_mute_ms=fe.inter_frame_mute_ms,
            trigger_mode=p.TRIGGER_MODE_NAMES.get(mode, self.settings["trigger_mode"]),
            median_filter=bool(p.parse_int_reply("MDAXMLGetMedianFilterStatus", rpc.call("MDAXMLGetMedianFilterStatus"))),
            mean_filter=bool(p.parse_int_reply("MDAXMLGetMeanFilterStatus", rpc.call("MDAXMLGetMeanFilterStatus"))))
        return dict(self.settings)

    def configure(self, **settings) -> None:
        unknown = sorted(set(settings) - set(_SETTINGS))
        if unknown:
            raise ValueError(f"unknown O3D201 setting(s): {', '.join(unknown)} (known: {', '.join(_SETTINGS)})")
        new = {**self.settings, **settings}
        if new["trigger_mode"] not in p.TRIGGER_MODES:
            raise ValueError(f"trigger_mode {new['trigger_mode']!r} not one of {sorted(p.TRIGGER_MODES)}")
        problem = self._frontend(new).validate()
        if problem:
            raise ValueError(problem)
        self._apply(new)
        self.settings = new
        self._configured = True

    @staticmethod
    def _frontend(s: dict) -> p.FrontendData:
        return p.FrontendData(int(s["modulation_frequency"]), int(s["sampling_mode"]), int(s["integration_time_us"]),
                              int(s["integration_time2_us"]), 20, int(s["inter_frame_mute_ms"]))

    def _apply(self, s: dict) -> None:
        rpc = self._need_rpc()
        fe = self._frontend(s)
        rpc.call("MDAXMLSetFrontendData", *fe.to_params())
        back = p.FrontendData.from_reply(rpc.call("MDAXMLGetFrontendData"))
        if back != fe:
            raise DeviceRefused(f"frontend data read back as {back}, set {fe}", code="readback", device=self.name)
        mode = p.TRIGGER_MODES[str(s["trigger_mode"])]
        rpc.call("MDAXMLSetTrigger", 0, 0, mode)
        got = rpc.call("MDAXMLGetTrigger")
        if p.parse_int_reply("MDAXMLGetTrigger", got, 1) != mode:
            raise DeviceRefused(f"trigger mode read back as {got[1:]}, set {mode}", code="readback", device=self.name)
        for key, setter in (("median_filter", "MDAXMLSetMedianFilterStatus"), ("mean_filter", "MDAXMLSetMeanFilterStatus")):
            want = 1 if s[key] else 0
            rpc.call(setter, want)
            getter = setter.replace("Set", "Get", 1)
            if p.parse_int_reply(getter, rpc.call(getter)) != want:
                raise DeviceRefused(f"{key} read back differs from {want}", code="readback", device=self.name)
        if self._posted:
            # A request posted under the old settings must not answer the next trigger:
            # drop it with the channel and post afresh (if armed).
            self._drop_image_channel()
            self._reopen_image_channel()

    # ------------------------------------------------------------ capture

    @property
    def _sync(self) -> bool:
        return self.settings["trigger_mode"] != "free"

    def arm(self) -> None:
        """Ready for triggered capture: post the synchronous request so it waits for the next trigger."""
        self._need_rpc()
        self._armed = True
        if self._sync and not self._posted:
            self._post()

    def trigger(self) -> None:
        """Software trigger. In a triggered mode the request is posted first, so trigger-then-grab works unarmed."""
        rpc = self._need_rpc()
        if self._sync and self._posted and self._post_age_s() > self.post_max_age_s:
            # The camera may have given up on a request this old: a fresh channel and request,
            # posted before the trigger, so this trigger is answered (no trigger is in flight).
            self._drop_image_channel()
            self.reposts += 1
        if self._sync and not self._posted:
            if self._img is None:
                self._reopen_image_channel()
            if not self._posted:
                self._post()
        rpc.call("MDAXMLTriggerImage")

    def grab(self, timeout_s: float | None = None) -> ToFFrame:
        timeout = self.timeout_s if timeout_s is None else timeout_s
        if self._img is None:
            self._reopen_image_channel()
        try:
            if self._sync:
                if not self._posted:
                    self._post()
            else:
                self._img_ch().send(p.encode_request([p.DISTANCE, p.AMPLITUDE], sync=False), timeout)
            deadline = time.monotonic() + timeout
            dist, _ = self._img_ch().read_image(max(deadline - time.monotonic(), 0.0))
            amp, t_host_ns = self._img_ch().read_image(max(deadline - time.monotonic(), 0.001))
            self._posted = False
        except DeviceTimeout:
            # The late answer would be taken for the next trigger's: drop the channel with it.
            self._drop_image_channel()
            try:  # short connect timeout: a vanished camera must not hold the failing grab much longer
                self._reopen_image_channel(min(self.timeout_s, _QUICK_REOPEN_S))
            except DeviceError:
                pass
            raise
        except (DeviceDisconnected, ProtocolError) as exc:
            # The stream lost its framing or its link: start a fresh channel now, so a trigger
            # fired before the next grab() is not missed (a dead camera just fails here; reconnect()).
            self._drop_image_channel()
            try:  # short connect timeout: a vanished camera must not hold the failing grab much longer
                self._reopen_image_channel(min(self.timeout_s, _QUICK_REOPEN_S))
            except DeviceError:
                pass
            exc.device = exc.device or self.name
            raise
        if (dist.image_type, amp.image_type) != (p.DISTANCE, p.AMPLITUDE):
            self._drop_image_channel()
            raise ProtocolError(f"expected distance+amplitude images, got types {dist.image_type}, {amp.image_type}",
                                offset=dist.offset + 8, device=self.name)
        if self._sync and self._armed:
            try:
                self._post()
            except DeviceError:
                self._drop_image_channel()  # the next grab reopens and posts
        return ToFFrame(distance=dist.data, amplitude=amp.data, header=dist.header.to_array(),
                        t_host_ns=t_host_ns, t_device_us=dist.header.timestamp_total_us)

    # ------------------------------------------------------------ internals

    def _post(self) -> None:
        self._img_ch().send(p.encode_request([p.DISTANCE, p.AMPLITUDE], sync=True), self.timeout_s)
        self._posted = True
        self._posted_ns = self.clock.monotonic_ns()

    def _post_age_s(self) -> float:
        return (self.clock.monotonic_ns() - self._posted_ns) / 1e9

    def _img_ch(self) -> ImageChannel:
        if self._img is None:
            raise DeviceDisconnected("image channel not open", device=self.name)
        return self._img

    def _drop_image_channel(self) -> None:
        if self._img is not None:
            self._img.close(quit=False)
            self._img = None
        self._posted = False

    def _reopen_image_channel(self, connect_timeout_s: float | None = None) -> None:
        self._need_rpc()
        self._img = ImageChannel(self.host, self._active_data_port, connect_timeout_s or self.timeout_s,
                                 device=self.name)
        self._posted = False
        if self._sync and self._armed:
            self._post()

    def _need_rpc(self) -> XmlRpcLink:
        if self._rpc is None:
            raise DeviceDisconnected("not open (call open())", device=self.name)
        return self._rpc

    def _heartbeat_loop(self) -> None:
        period_ns = int(self.heartbeat_s * 1e9)
        due = self.clock.monotonic_ns() + period_ns
        while True:
            try:
                if not self.clock.sleep_until(due, self._hb_stop):
                    return
            except TimeoutError:  # a virtual clock nobody advances: keep waiting
                continue
            if self._hb_stop.is_set():
                return
            due = self.clock.monotonic_ns() + period_ns
            rpc = self._rpc
            if rpc is None:
                return
            try:
                rpc.call("MDAXMLHeartbeat")
                self.heartbeats_sent += 1
                self.last_heartbeat_error = None
            except DeviceError as exc:
                self.last_heartbeat_error = exc
