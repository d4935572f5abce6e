"""The one MAVLink layer of skyservo: everything that knows MAVLink bytes lives in this package.

Modules, each named for what it holds (docs/wire.md §14 has the layout):

* :mod:`.framing` — the X.25 CRC and frame iteration over datagrams / byte streams (MAVLink 2
  and 1, signed frames; garbage and partial frames counted, never raised);
* :mod:`.packing` — :class:`~.packing.MessagePacker` / :class:`~.packing.MessageDecoder`, the fast
  unsigned pack / decode of one message type (byte-identical with pymavlink);
* :mod:`.sender` — :class:`~.sender.Sender`: sequence numbers per source (sysid, compid) and the
  signing path (fast packer unsigned, pymavlink's signer with a key);
* :mod:`.signing` — the signing-key file loader, the signing timestamp, signature checks;
* :mod:`.tlog` — the tlog record format (one timestamp rule), writer and reader;
* :mod:`.statustext` — STATUSTEXT chunking (UTF-8 safe, MAVLink 2 chunk ids);
* :mod:`.modes` — the mode tables a client decodes HEARTBEATs and builds DO_SET_MODE with;
* :mod:`.transport` — link-URL parsing and the UDP transport with the peer-binding rule.

pymavlink must be imported after :func:`flightcore.mavlink_env.configure` (the entry points do
that); importing this package itself imports nothing from pymavlink — the submodules do.
No paper equation lives here.
"""
