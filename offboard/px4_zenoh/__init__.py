"""PX4 v1.17+ over its zenoh bridge: messages, keys, conversions and links."""
