"""An example regpipe plugin: a farthest-point sampler in numpy and a trimmed-ICP registrar on regpipe.kit."""
