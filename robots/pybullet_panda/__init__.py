"""The PyBullet world: a Panda on a table, five pick-and-place tasks with physical success
predicates, and a scripted human-like expert that records demonstrations.

    config.py  SimConfig                       world.py   PandaWorld
    tasks.py   Task, TASKS, the predicates      expert.py  record_demo -> ExpertResult

    from robots.pybullet_panda.expert import record_demo
    result = record_demo("ketchup", seed=0)     # result.demo (skills.demo.Demo), result.success
    result.save("ketchup.hdf5")

Nothing is imported here, so `robots.pybullet_panda.tasks` loads without pybullet.
"""
