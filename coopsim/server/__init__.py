"""Mapping server: messages, store, transports (in-process and Zenoh) and the robot-side client.

See ``docs/protocol.md``. Typical in-process use::

    hub = InProcessHub()
    server = MappingServer(feature_names, ServerConfig(), db_path=":memory:")
    endpoint = hub.server_endpoint()
    endpoint.set_query_handler(server.answer_query)
    client = RobotClient(hub.client_endpoint("atrvjr_0"), "atrvjr_0", "atrv_jr", robot_feature_names)
    # every tick: client.add_observation(t, x, heading=h); client.step(t); server.pump(endpoint)
"""

from coopsim.server.client import RobotClient
from coopsim.server.messages import PROTOCOL_VERSION, MessageError, VictimSighting
from coopsim.server.server import MappingServer, ServerConfig
from coopsim.server.store import Store, StoreError
from coopsim.server.transport import ClientEndpoint, InProcessHub, LossyClientEndpoint, ServerEndpoint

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
    "VictimSighting",
]
