"""Decoding Foxglove protobuf messages the way a Foxglove client does: from the schema
the server advertises (a base64 FileDescriptorSet), with Google's ``protobuf`` package,
none of foxglove-sdk's code."""

import base64

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory


def message_class(schema_name: str, schema: bytes):
    """The message class named ``schema_name`` in a serialised FileDescriptorSet."""
    files = descriptor_pb2.FileDescriptorSet.FromString(schema)
    pool = descriptor_pool.DescriptorPool()
    for f in files.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


def decode_advertised(channel: dict, payload: bytes):
    """A message of an advertised channel (its ``schema`` is base64 text)."""
    assert channel["schemaEncoding"] == "protobuf", channel
    cls = message_class(channel["schemaName"], base64.b64decode(channel["schema"]))
    return cls.FromString(payload)


def decode(message):
    """A foxglove-sdk message object, encoded and decoded through its own schema."""
    schema = type(message).get_schema()
    return message_class(schema.name, bytes(schema.data)).FromString(bytes(message.encode()))
