#!/usr/bin/env python3
"""Tracks the paper's noisy step through ccbetad and prints estimates and betas.

    PYTHONPATH=build/client/python python3 client/python/examples/noisy_step.py \
        --target unix:var/ccbetad.sock
"""

import argparse
import random

from ccbeta import Client, fixed_rule


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--target", default="127.0.0.1:50051")
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--seed", type=int, default=1997)
    args = parser.parse_args()

    client = Client(args.target)
    for name, rule in (("py.ccbeta", None), ("py.fixed", fixed_rule(0.1))):
        table = client.create_table(name, shape=[1], rule=rule,
                                    description="python example: the noisy step")
        if table.total_updates:
            client.reset_table(name)

    results = {"py.ccbeta": [], "py.fixed": []}
    rng = random.Random(args.seed)
    returns = []
    with client.update_stream(f"python-example/{args.seed}",
                              on_result=lambda r: results[r.table].append(r)) as stream:
        for t in range(1, args.steps + 1):
            z = (1.0 if t > 400 else 0.0) + rng.uniform(-0.25, 0.25)
            returns.append(z)
            stream.add_batch("py.ccbeta", [0], [z])
            stream.add_batch("py.fixed", [0], [z])
        stream.drain(timeout=60, durable=True)

    print(f"{'step':>5} {'return':>8} | {'ccBeta Q':>9} {'beta':>7} | {'fixed Q':>9}")
    for t in list(range(396, 416)) + [500, args.steps]:
        c, f = results["py.ccbeta"][t - 1], results["py.fixed"][t - 1]
        print(f"{t:5d} {returns[t - 1]:8.4f} | {c.estimates[0]:9.4f} {c.betas[0]:7.4f} | "
              f"{f.estimates[0]:9.4f}")


if __name__ == "__main__":
    main()
