"""``regpipe sample``: resample one cloud with one sampler and write it."""

from __future__ import annotations

import json
import time

from regpipe.cli import clouds
from regpipe.io import write_cloud
from regpipe.kit.warmup import warm_up
from regpipe.registry import default_registry
from regpipe.cli.guards import json_output


def cmd_sample(args) -> int:
    import numpy as np

    sampler = default_registry().create("sampler", args.sampler, where="--sampler")
    cloud = clouds.load(args.input)
    warmup_s = warm_up(sampler)  # compiling is not sampling: timed apart
    start = time.perf_counter()
    out = sampler.sample(cloud, np.random.default_rng(args.seed))
    elapsed = time.perf_counter() - start
    write_cloud(args.output, out)
    summary = {"input_points": len(cloud), "output_points": len(out), "elapsed_s": elapsed, "warmup_s": warmup_s,
               "output": str(args.output)}
    if args.json:
        print(json.dumps(summary), file=json_output())
    else:
        warm = f" (after {warmup_s:.2f} s of warm-up)" if warmup_s >= 0.01 else ""
        print(f"{len(cloud)} -> {len(out)} points in {elapsed:.3f} s{warm}, written to {args.output}")
    return 0
