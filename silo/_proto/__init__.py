"""Generated protobuf/gRPC code (`silo._proto.silo.v1`); made by `scripts/gen_proto.py`, not committed."""
