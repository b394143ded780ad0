"""The service's commands (``sagmcs train``, ``serve``, ``query``, ``experiment run``) and their
flags: arguments in, a run or a client call, tables or ``--json`` out, one-line errors."""
