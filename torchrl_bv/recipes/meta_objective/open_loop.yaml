# Open-loop meta-objective: roll the mean prediction H steps with the recorded actions, then the
# NLL of the recorded state one step later; averaged over K validation windows.
_target_: torchrl_bv.meta.OpenLoopNLL
horizon: 10               # H, open-loop steps before the scored prediction
num_sequences: 256        # K, windows sampled from the validation split
