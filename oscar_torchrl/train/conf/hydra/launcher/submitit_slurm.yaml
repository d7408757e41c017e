# One Slurm job per configuration (hydra-submitit-launcher). Set the partition, e.g.
#   python train.py -m hydra/launcher=submitit_slurm hydra.launcher.partition=gpu seed=0,1,2
# A job stopped by SIGUSR2 (a time limit ahead, or a preemption) checkpoints its current step;
# submitit requeues it into the same run dir with resume=auto, which continues from there: at
# most max_num_timeout times for time limits (set timeout_min and signal_delay_s to match the
# partition), any number of times for preemptions.
_target_: hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
timeout_min: 1440
cpus_per_task: 8
gpus_per_node: 1
tasks_per_node: 1
mem_gb: 32
nodes: 1
name: ${hydra.job.name}
stderr_to_stdout: false
partition: null
qos: null
comment: null
constraint: null
exclude: null
gres: null
cpus_per_gpu: null
gpus_per_task: null
mem_per_gpu: null
mem_per_cpu: null
account: null
signal_delay_s: 120
max_num_timeout: 5
additional_parameters: {}
array_parallelism: 256
setup: null
