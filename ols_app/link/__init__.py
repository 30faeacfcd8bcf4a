"""Station <-> overview link: versioned messages, msgpack codec, ZeroMQ transport, CURVE keys."""
