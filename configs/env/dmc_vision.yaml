# DeepMind Control from 64x64 pixels (docs/backbone.md §1).
task: walker_walk                 # any dm_control suite task: cheetah_run, walker_stand, ...
image_size: 64
action_repeat: 2                  # env frames per agent step
time_limit: 1000                  # env frames per episode
camera: null                      # null: 0 (quadruped 2, fish 3)
shadows: true                     # MuJoCo's shadow maps, as dm_control renders
antialias: true                   # multisample anti-aliasing, as dm_control renders
