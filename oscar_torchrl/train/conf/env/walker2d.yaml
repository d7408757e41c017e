# gym_id (the Gymnasium v5 MuJoCo env) and the D4RL reference scores come from oscar_torchrl's own tables
# (evaluation.GYM_IDS, data.scores.D4RL_REF_SCORES); env.gym_id=... evaluates in another env.
name: walker2d
