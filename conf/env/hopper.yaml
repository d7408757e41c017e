name: hopper
gym_id: Hopper-v5
ref_min_score: -20.272305
ref_max_score: 3234.3
