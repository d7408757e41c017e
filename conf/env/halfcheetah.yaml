name: halfcheetah
gym_id: HalfCheetah-v5
ref_min_score: -280.178953
ref_max_score: 12135.0
