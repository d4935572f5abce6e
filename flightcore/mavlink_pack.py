"""Former home of the fast packer; it now lives in :mod:`flightcore.mavlink.packing`.

Kept as a re-export so callers not yet migrated keep working; new code imports the layer.
"""

from flightcore.mavlink.packing import MAVLINK2_MAGIC, MessageDecoder, MessagePacker, x25_crc  # noqa: F401
