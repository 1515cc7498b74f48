"""Gateways: the cell's state, counters and alarms on the plant's networks (OPC UA with PackML states).

Each gateway is a process beside the controller that follows its status endpoint; nothing of the cycle
waits for it.
"""
