"""The wire: typed messages, msgpack codec, key expressions, zenoh config, scenarios.

The only place bytes become typed messages. No numpy; zenoh is imported only
by ``protocol.zconfig.build_config``.
"""
