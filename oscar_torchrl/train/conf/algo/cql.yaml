# @package _global_
# CQL(H): OSCAR's Eq. 8 taken at the dataset's states instead of D_ood, the same critics and sizes.
# Conservative weight 5 (d3rlpy's and CORL's locomotion setting), N = loss.num_random; 3 critics like
# OSCAR (loss.num_qvalue_nets=2 gives the usual 2-critic CQL). cql.next_state_actions=true adds
# reference CQL's N policy actions drawn at the next states.
algo:
  name: cql
loss:
  beta: 5.0
