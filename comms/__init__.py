"""comms: the swarm's wire (keys, message schemas and codec, Zenoh sessions, the Bus, neighbour tables).

Importing the package imports nothing: network-free code can use `comms.keys`, `comms.messages`,
`comms.codec` and `comms.neighbours` without loading zenoh. See comms/README.md.
"""
