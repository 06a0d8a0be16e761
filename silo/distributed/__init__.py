"""Distributed SILO: gRPC weight serving (`weights_service`, `weights_client`) and its auth/TLS (`auth`).

Import the submodules directly; this package imports nothing so `import silo` stays light.
"""
