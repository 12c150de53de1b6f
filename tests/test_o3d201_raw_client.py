"""A client written from the public O3D2xx protocol facts alone (XML-RPC + raw socket), against the fake.

Only the fake is imported from drivers; everything the client does is spelled out here, so a fake
that drifted from the documented protocol (and a driver drifting with it) fails this test.
"""

import socket
import struct
import xmlrpc.client

from drivers.o3d201.fake import FakeO3D201  # only to start the fake


def _recv_exact(sock: socket.socket, n: int) -> bytes:
    buf = b""
    while len(buf) < n:
        chunk = sock.recv(n - len(buf))
        assert chunk, "camera closed the image channel"
        buf += chunk
    return buf


def test_plain_client_reads_a_distance_image():
    with FakeO3D201() as fake:
        rpc = xmlrpc.client.ServerProxy(f"http://127.0.0.1:{fake.xmlrpc_port}/RPC2")
        status, firmware, device_type = rpc.MDAXMLConnectCP("127.0.0.1", 0)
        assert status == 0 and device_type.startswith("O3D2") and firmware
        assert rpc.MDAXMLSetWorkingMode(1)[0] == 0  # start the image server
        status, port = rpc.MDAXMLGetTCPPortCP()[:2]
        assert status == 0 and port == fake.data_port
        assert rpc.MDAXMLSetFrontendData(0, 1, 0, 0, 800, 1600, 20, 20) == [0]
        assert rpc.MDAXMLSetTrigger(0, 0, 4)[0] == 0  # software trigger
        with socket.create_connection(("127.0.0.1", port), timeout=5) as sock:
            sock.sendall(b"D")  # upper case: the next triggered frame
            assert rpc.MDAXMLTriggerImage()[0] == 0
            block = _recv_exact(sock, (94 + 64 * 50) * 4)
            sock.sendall(b"q")
        assert rpc.MDAXMLDisconnectCP("127.0.0.1")[0] == 0
    values = struct.unpack(">%df" % (94 + 64 * 50), block)
    header, pixels = values[:94], values[94:]
    assert header[1] == 94 * 4  # header size in bytes
    assert header[2] == 1  # distance image
    assert header[6] == 1  # modulation frequency index as set
    assert header[9] == 800 and header[10] == 1600  # integration times
    assert header[23] == 4  # current trigger mode
    # the default fake scene: plane at 1.20 m, box top at 0.85 m; pixel (row 23, col 31) looks at the box
    centre = pixels[23 * 64 + 31]
    assert abs(centre - 0.85) < 0.01
    assert abs(pixels[45 * 64 + 5] - 1.20 * (1 + ((5 - 31.5) ** 2 + (45 - 23.5) ** 2) / 88.0 ** 2) ** 0.5) < 1e-4
