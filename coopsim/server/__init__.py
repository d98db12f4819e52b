"""Mapping server: messages, store, transports (in-process and Zenoh) and the robot-side client.

See ``docs/protocol.md``. Typical in-process use::

    hub = InProcessHub()
    server = MappingServer(feature_names, ServerConfig(), db_path=":memory:")
    endpoint = hub.server_endpoint()
    endpoint.set_query_handler(server.answer_query)
    client = RobotClient(hub.client_endpoint("atrvjr_0"), "atrvjr_0", "atrv_jr", robot_feature_names)
    # every tick: client.add_observation(t, x, heading=h); client.step(t); server.pump(endpoint)

Over the network (the server runs as ``coopsim serve --listen tcp/127.0.0.1:7447 --db FILE``), the
robot's endpoint comes from :func:`connect` instead of the hub; everything else is the same::

    endpoint = connect("tcp/127.0.0.1:7447", "atrvjr_0")     # -> ClientEndpoint
    client = RobotClient(endpoint, "atrvjr_0", "atrv_jr", robot_feature_names)
    # every tick: client.add_observation(t, x, heading=h); client.step()   (wall-clock resends)
"""

from coopsim.server.client import RobotClient
from coopsim.server.messages import PROTOCOL_VERSION, MessageError, VictimSighting
from coopsim.server.server import MappingServer, ServerConfig
from coopsim.server.store import Store, StoreError
from coopsim.server.transport import (
    ClientEndpoint,
    InProcessHub,
    LossyClientEndpoint,
    ServerEndpoint,
    TransportError,
)
from coopsim.server.zenoh_transport import connect, listen

__all__ = [
    "PROTOCOL_VERSION",
    "ClientEndpoint",
    "InProcessHub",
    "LossyClientEndpoint",
    "MappingServer",
    "MessageError",
    "RobotClient",
    "ServerConfig",
    "ServerEndpoint",
    "Store",
    "StoreError",
    "TransportError",
    "VictimSighting",
    "connect",
    "listen",
]
