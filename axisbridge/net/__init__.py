"""Who may talk to the hub's sockets, and noticing a dead peer.

* :mod:`axisbridge.net.allow`: the sender allow-list of the UDP sources.
* :mod:`axisbridge.net.keepalive`: TCP keepalive on a client socket.
* :mod:`axisbridge.net.curve`: ZeroMQ CURVE key files and the server's client allow-list.
* :mod:`axisbridge.net.listen`: whether a bound address is every interface.

See docs/security.md.
"""
