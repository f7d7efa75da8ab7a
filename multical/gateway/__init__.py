"""The OPC UA bridge between a cell's PLC and the service (docs/integration-opcua.md).

:mod:`multical.gateway.nodes` is the address space (the node map, shaped after OPC 40010-1
Robotics), :mod:`multical.gateway.security` the certificates and users,
:mod:`multical.gateway.simulator` a PLC simulator serving that address space with the virtual
cell's physics behind it, :mod:`multical.gateway.plc` the bridge's OPC UA session (the move
handshake over subscriptions) and :mod:`multical.gateway.bridge` the gateway contract on top
of it, reusing :mod:`multical.cell`'s client, retry policy, journal and job runner. Needs the
``gateway`` extra (asyncua); never imports the service.
"""
