# @package _global_
# World models of MPE predator-prey: one network per agent, 3 hidden layers x 100 ReLU units.
model:                    # one world model per agent group, evaluated together
  _target_: torchrl_bv.modules.MultiGroupWorldModel
  _convert_: all          # pass the groups as a plain dict of models
  groups:                 # agent group -> its world model (torchrl key prefix)
    adversary:            # the 3 predators, each with its own network
      _target_: torchrl_bv.modules.GaussianWorldModel
      observation_dim: 16  # per predator: own velocity, position, obstacles, others
      action_dim: 5       # mpe2 discrete moves: no-op, left, right, down, up
      group: adversary    # torchrl agent group (keys ("adversary", ...))
      n_agents: 3         # predators
      discrete_actions: true  # actions are move indices, one-hot encoded inside
      hidden_sizes: [100, 100, 100]  # 3 hidden layers x 100 units
      activation_class:   # activation after each hidden layer
        _target_: hydra.utils.get_class
        path: torch.nn.ReLU  # any torch.nn.Module class, e.g. torch.nn.Tanh
    agent:                # the prey
      _target_: torchrl_bv.modules.GaussianWorldModel
      observation_dim: 14  # the prey sees no other prey
      action_dim: 5       # the same discrete moves
      group: agent        # torchrl agent group of the prey
      n_agents: 1         # one prey
      discrete_actions: true  # move indices
      hidden_sizes: ${model.groups.adversary.hidden_sizes}  # same hyperparameters for every agent
      activation_class: ${model.groups.adversary.activation_class}  # same activation
