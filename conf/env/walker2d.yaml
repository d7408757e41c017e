name: walker2d
gym_id: Walker2d-v5
ref_min_score: 1.629008
ref_max_score: 4592.3
