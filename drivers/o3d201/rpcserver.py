"""The camera side of the XML-RPC link: a threaded server on ``/RPC2``, as the camera serves it.

Both the fake camera and the recording tap answer XML-RPC like a camera; this is the one
server they share (quiet: no request log on stderr).
"""

from __future__ import annotations

import socketserver
from xmlrpc.server import SimpleXMLRPCRequestHandler, SimpleXMLRPCServer

RPC_PATH = "/RPC2"


class QuietHandler(SimpleXMLRPCRequestHandler):
    rpc_paths = (RPC_PATH,)

    def log_message(self, *args) -> None:  # keep test and CLI output clean
        pass


class XmlRpcServer(socketserver.ThreadingMixIn, SimpleXMLRPCServer):
    daemon_threads = True
    allow_reuse_address = True


def serve_xmlrpc(host: str, port: int, instance: object) -> XmlRpcServer:
    """Bind ``host:port`` (0 = any free port) and dispatch every call to ``instance``'s methods.
    The caller runs ``serve_forever()`` on a thread and ``shutdown()`` + ``server_close()`` at the end."""
    server = XmlRpcServer((host, port), requestHandler=QuietHandler, allow_none=True, logRequests=False)
    server.register_instance(instance)
    return server
