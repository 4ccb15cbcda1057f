"""flypend-eval: controller and physics in lockstep, far faster than real time."""
