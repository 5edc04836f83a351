"""Python client of the ccbeta estimator service.

    from ccbeta import Client
    client = Client("127.0.0.1:50051")
    client.create_table("q", shape=[1024, 4])             # ccBeta, the paper's settings
    with client.update_stream("stumpy/q") as stream:      # a stable producer id
        stream.add("q", 517, 0.25)
        stream.drain(durable=True)
    print(client.lookup("q", [517]))
    q = client.table("q", producer_id="stumpy/lockstep")
    print(q.apply([517], [0.5]).estimates)                # lockstep: the new estimates

Results are numpy arrays where numpy is installed, lists otherwise.

The update stream gives the same guarantee as the C++ client: every batch is
applied exactly once across dropped connections and server restarts, and
each batch's result reaches `on_result` once.
"""

from ccbeta.client import (BatchResult, CcbetaError, Client, Table, UpdateStream, ccbeta_rule,
                           fixed_rule, reducing_rule, rule)

__all__ = ["BatchResult", "CcbetaError", "Client", "Table", "UpdateStream", "ccbeta_rule",
           "fixed_rule", "reducing_rule", "rule"]
