"""A Foxglove WebSocket client for the tests (``pytest.ini`` puts this folder on sys.path): it
speaks the protocol the SDK serves, as the Foxglove app does, to a ``positioner foxglove`` or a
launched ``foxglove_bridge``."""

from __future__ import annotations

import asyncio
import json
import socket
import struct
import time

SUBPROTOCOL = 'foxglove.sdk.v1'
#: The opcode of a binary message-data frame (server to client).
MESSAGE_DATA = 1
#: The opcodes of a binary service call (client to server) and of its answer (server to client).
SERVICE_CALL_REQUEST, SERVICE_CALL_RESPONSE = 2, 3


def listening(port: int) -> bool:
    """Whether a server accepts connections on 127.0.0.1:``port`` now."""
    try:
        socket.create_connection(('127.0.0.1', port), timeout=1.0).close()
    except OSError:
        return False
    return True


class Client:
    """A Foxglove WebSocket client: the JSON and binary messages as the protocol has them
    (https://github.com/foxglove/ws-protocol/blob/main/docs/spec.md)."""

    def __init__(self, port: int) -> None:
        self.port = port

    async def __aenter__(self):
        import websockets

        self.ws = await websockets.connect(
            f'ws://127.0.0.1:{self.port}', subprotocols=[SUBPROTOCOL], max_size=2**24
        )
        assert self.ws.subprotocol == SUBPROTOCOL
        self.channels: dict[str, dict] = {}
        self.services: dict[str, dict] = {}
        self.statuses: list[str] = []
        self.server_info: dict = {}
        self.arrivals: list[float] = []  # monotonic receipt of each message-data frame
        self.answers: dict[int, bytes | str] = {}  # call id -> response payload, or failure
        return self

    async def __aexit__(self, *_exc):
        await self.ws.close()

    async def receive(self, timeout_s: float):
        """The next message (JSON decoded, or bytes); advertisements, statuses, the arrival of
        each message and the answer of each service call are kept."""
        message = await asyncio.wait_for(self.ws.recv(), timeout_s)
        if isinstance(message, str):
            message = json.loads(message)
            if message['op'] == 'advertise':
                self.channels.update({c['topic']: c for c in message['channels']})
            elif message['op'] == 'advertiseServices':
                self.services.update({s['name']: s for s in message['services']})
            elif message['op'] == 'status':
                self.statuses.append(message['message'])
            elif message['op'] == 'serverInfo':
                self.server_info = message
            elif message['op'] == 'serviceCallFailure':
                self.answers[message['callId']] = message['message']
        elif message[0] == MESSAGE_DATA:
            self.arrivals.append(time.monotonic())
        elif message[0] == SERVICE_CALL_RESPONSE:
            _service, call, length = struct.unpack_from('<III', message, 1)
            assert message[13 : 13 + length] == b'cdr'
            self.answers[call] = message[13 + length :]
        return message

    async def until(self, predicate, timeout_s: float = 30.0):
        """Receive until ``predicate(message)``; that message."""
        deadline = time.monotonic() + timeout_s
        while True:
            remaining_s = deadline - time.monotonic()
            assert remaining_s > 0, 'not received in time'
            try:
                message = await self.receive(remaining_s)
            except TimeoutError:
                continue
            if predicate(message):
                return message

    async def send(self, **message) -> None:
        await self.ws.send(json.dumps(message))

    async def subscribe(self, topic: str, subscription: int) -> None:
        """Subscribe to the channel of ``topic`` (advertised)."""
        channel = self.channels[topic]['id']
        await self.send(op='subscribe', subscriptions=[{'id': subscription, 'channelId': channel}])

    async def parameters(self, *names: str) -> dict:
        """name -> value of the parameters named (all of them if none), as the server answers."""
        request = f'get{time.monotonic_ns()}'
        await self.send(op='getParameters', parameterNames=list(names), id=request)
        reply = await self.until(lambda m: isinstance(m, dict) and m.get('id') == request)
        return {p['name']: p.get('value') for p in reply['parameters']}

    async def call(self, service: str | int, request, call: int) -> None:
        """Send ``request`` (a ROS request message) as CDR to ``service`` (an advertised one's
        name, or any id), as call ``call``; its answer comes to :attr:`answers`."""
        from rclpy.serialization import serialize_message

        service_id = self.services[service]['id'] if isinstance(service, str) else service
        header = struct.pack('<BIII', SERVICE_CALL_REQUEST, service_id, call, 3)
        await self.ws.send(header + b'cdr' + serialize_message(request))

    async def answer(self, call: int, response_class, timeout_s: float):
        """The answer to call ``call``: its response decoded, or the failure's message (str)."""
        from rclpy.serialization import deserialize_message

        await self.until(lambda _m: call in self.answers, timeout_s)
        answer = self.answers.pop(call)
        return answer if isinstance(answer, str) else deserialize_message(answer, response_class)
