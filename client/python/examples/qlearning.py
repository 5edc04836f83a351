#!/usr/bin/env python3
"""Tabular Q-learning on a chain of 10 states through ccbetad.

The agent starts at 0, steps left or right, and earns 1 on reaching state 9.
The Q-table lives in the server under ccBeta; each step is one lockstep
apply, whose reply carries the new estimate, so the agent keeps an exact
mirror of its table without reading it back. The same program is in
client/node/examples/qlearning.js and client/examples/qlearning.cc.

    python3 client/python/examples/qlearning.py --target unix:var/ccbetad.sock
"""

import argparse

from ccbeta import Client

STATES, ACTIONS = 10, 2  # actions: 0 left, 1 right
GOAL = STATES - 1
GAMMA, EPSILON = 0.9, 0.1


class XorShift32:
    """The examples' shared generator: the same run for the same seed in every language."""

    def __init__(self, seed):
        self.state = (seed & 0xFFFFFFFF) or 1

    def random(self):
        x = self.state
        x ^= (x << 13) & 0xFFFFFFFF
        x ^= x >> 17
        x ^= (x << 5) & 0xFFFFFFFF
        self.state = x
        return x / 2**32


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--target", default="127.0.0.1:50051")
    parser.add_argument("--episodes", type=int, default=300)
    parser.add_argument("--seed", type=int, default=1997)
    args = parser.parse_args()
    rng = XorShift32(args.seed)

    def greedy(q, s):
        left, right = q[s * ACTIONS], q[s * ACTIONS + 1]
        if left == right:
            return 0 if rng.random() < 0.5 else 1
        return 1 if right > left else 0

    with Client(args.target) as client:
        client.create_table("py.chain", shape=[STATES, ACTIONS],
                            description="python example: Q-learning on a chain")
        client.reset_table("py.chain")
        with client.table("py.chain", producer_id=f"python-example/{args.seed}") as table:
            q = [e.estimate for e in table.lookup(range(STATES * ACTIONS))]
            steps = 0
            for _ in range(args.episodes):
                s, t = 0, 0
                while t < 100 and s != GOAL:
                    if rng.random() < EPSILON:
                        a = 0 if rng.random() < 0.5 else 1
                    else:
                        a = greedy(q, s)
                    nxt = max(0, min(GOAL, s + (1 if a == 1 else -1)))
                    target = 1.0 if nxt == GOAL else GAMMA * max(q[nxt * ACTIONS],
                                                                 q[nxt * ACTIONS + 1])
                    key = s * ACTIONS + a
                    q[key] = float(table.apply([key], [target]).estimates[0])
                    s, t, steps = nxt, t + 1, steps + 1
            table.sync()
    policy = "".join(">" if q[s * ACTIONS + 1] > q[s * ACTIONS] else "<" for s in range(GOAL))
    s, walk = 0, 0
    while s != GOAL and walk < 100:
        s = max(0, s + (1 if q[s * ACTIONS + 1] > q[s * ACTIONS] else -1))
        walk += 1
    print(f"{args.episodes} episodes, {steps} updates")
    print(f"V(0) = {max(q[0], q[1]):.4f} (exactly {GAMMA ** (GOAL - 1):.4f} when learned)")
    print(f"greedy policy: {policy}, {walk} steps to the goal")


if __name__ == "__main__":
    main()
