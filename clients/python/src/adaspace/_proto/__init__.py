"""Generated protobuf/gRPC stubs for adaspace.v1 (see scripts/regen_proto.sh).

The modules beside this file are generated from proto/adaspace/v1/action_space.proto
and committed; do not edit them by hand. This package is internal: the public API is
`adaspace.Client` and friends.
"""

from . import action_space_pb2, action_space_pb2_grpc

__all__ = ["action_space_pb2", "action_space_pb2_grpc"]
