"""Multi-host separation study: each process computes its share of the sample blocks.

On a cluster, start one process per host (all see the same --checkpoint folder):

    python examples/multihost_separation.py --coordinator HOST0:1234 --num-processes 2 --process-id 0
    python examples/multihost_separation.py --coordinator HOST0:1234 --num-processes 2 --process-id 1

then assemble the result once (any machine that sees the folder):

    python examples/multihost_separation.py --merge

Without --coordinator the processes run independently (e.g. two shells on one machine), which
gives the same numbers: samples are keyed by block, never by process. Each process shards its
blocks over its own local devices.
"""

import argparse

import jax
import numpy as np

import nanosat_jax as nj
from nanosat_jax.presets import samsat_qb50_like


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--coordinator")
    p.add_argument("--num-processes", type=int, default=1)
    p.add_argument("--process-id", type=int, default=0)
    p.add_argument("--merge", action="store_true")
    p.add_argument("--n", type=int, default=200_000)
    p.add_argument("--checkpoint", default="multihost_checkpoints")
    args = p.parse_args()
    if args.coordinator:
        jax.distributed.initialize(args.coordinator, args.num_processes, args.process_id)
        worker = (jax.process_index(), jax.process_count())
    else:
        worker = (args.process_id, args.num_processes)
    sampler = nj.SeparationSampler(nj.NormalRates.article(np.deg2rad(0.2)))
    result = nj.separation_study(
        samsat_qb50_like(), sampler, jax.random.PRNGKey(0), args.n, checkpoint_dir=args.checkpoint,
        worker=None if args.merge else worker, progress=False,
    )
    if result is None:
        print(f"process {worker[0]} of {worker[1]}: blocks written to {args.checkpoint}")
    else:
        np.save(f"{args.checkpoint}/beta_bar.npy", result.samples["beta_bar"])
        print(f"E[β̄] = {result.summary['beta_bar']['mean']:.6f} m²/kg over {args.n} samples")


if __name__ == "__main__":
    main()
