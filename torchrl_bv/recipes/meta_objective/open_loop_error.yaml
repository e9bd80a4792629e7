# Open-loop error meta-objective (beyond the paper): the mean squared error, in raw state
# space, of the model's mean prediction rolled H steps with the recorded actions against the
# recorded state H steps ahead (what mean-propagating MPC plans with); mean over K windows.
_target_: torchrl_bv.meta.OpenLoopError
horizon: 10               # H >= 1, mean steps rolled out before the scored state (1: one-step error)
num_sequences: 256        # K, windows sampled from the validation split (as open_loop)
