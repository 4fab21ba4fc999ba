# The ten offline tasks: seven dynamic-UAV and three static-box encounters.
name: default
tasks: [task01, task02, task03, task04, task05, task06, task07, task08, task09, task10]
shrinkage: null      # Ledoit-Wolf intensity when null
frozen_test: true    # cost of each task's mean weights frozen vs the init frozen vs learning from the init
frozen_episodes: 8   # randomised episodes of the task, the same for the three
overwrite: false     # build-task-bank: true replaces a complete bank.h5 built with another config (else exit 2)
