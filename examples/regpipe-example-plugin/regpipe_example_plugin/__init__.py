"""An example regpipe plugin: one sampler, farthest-point sampling in numpy."""
