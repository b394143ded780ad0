"""The launcher's port check before Ray starts (no cluster: a taken port fails in well under a
second instead of after the ~20 s start of Ray and the actors)."""

import socket

import pytest

from services.run.launch import Endpoints, check_ports_free


@pytest.mark.parametrize("field, what", [("metrics_port", "metrics"), ("grpc_port", "gRPC")])
def test_a_taken_port_is_refused_with_the_servers_message(field, what):
    with socket.create_server(("127.0.0.1", 0)) as taken:
        port = taken.getsockname()[1]
        with pytest.raises(OSError, match=rf"^{what}: cannot bind 127\.0\.0\.1:{port} "
                                          r"\(Address already in use\)$"):
            check_ports_free(Endpoints(**{field: port}), "127.0.0.1")
        # the host of the endpoints wins over the config's default
        with pytest.raises(OSError, match=f"cannot bind 127.0.0.1:{port}"):
            check_ports_free(Endpoints(host="127.0.0.1", **{field: port}), "0.0.0.0")


def test_free_any_and_unserved_ports_pass_and_stay_free():
    with socket.create_server(("127.0.0.1", 0)) as probe:
        free = probe.getsockname()[1]
    check_ports_free(Endpoints(metrics_port=free, grpc_port=0), "127.0.0.1")
    check_ports_free(Endpoints(), "127.0.0.1")
    with socket.create_server(("127.0.0.1", free)):       # the check let go of it
        pass
