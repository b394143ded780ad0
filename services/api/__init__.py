"""Python modules generated from ``proto/sagmcs/v1/*.proto`` by ``proto/generate.sh`` (do not
edit by hand; a test checks they match the .proto files).

    from services.api import evaluator_pb2, evaluator_pb2_grpc
"""
