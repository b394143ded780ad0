"""What a run serves: the ``sagmcs.v1.Evaluator`` gRPC API (code generated from
``proto/sagmcs/v1/*.proto`` by ``proto/generate.sh`` — do not edit ``*_pb2*.py`` by hand; a test
checks they match — its message conversion, servicer and evaluation sources) and the Prometheus
exporter.

    from services.api.v1 import evaluator_pb2, evaluator_pb2_grpc
"""
