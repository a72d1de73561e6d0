"""A live loop over OPC UA: the plant simulator as a server (:mod:`.server`), the
controller as a client (:mod:`.client`), their node names (:mod:`.nodes`) and security
(:mod:`.security`). See ``docs/live-loop.md``."""
