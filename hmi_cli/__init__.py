"""The operator's text HMI (``cell hmi``): status and commands over the controller's endpoint.

It imports only the links' status/command API (:mod:`cell.io.links.endpoint`, the typed snapshot of
:mod:`cell.io.links.status`) and the state names (:mod:`cell.states.names`) (DESIGN.md §2; decision 0018).
"""
