"""``python -m experiments.bench``: what the distributed runtime costs, measured in one run.

1. **Lockstep transport overhead per step**, 5 agents, ``reference`` (no
   smoother): the per-step wall time of the real runtime (world + 5 agent
   processes over Zenoh on loopback, started by ``python -m launch``) against a
   baseline measured in the same run: the same steps in one process with no
   transport, through the closed loop's owner (``analysis.closedloop.run_episode``:
   the world's own ``Stepper`` and the agents' own pipeline, timed between
   consecutive steps by the ``Stepper``'s ``on_step`` hook).
2. **Wall time of a 60 s pentagon episode** with the ``infinite`` controller
   (target ≤ 6 s on 2 cores, ≥ 10× faster than real time), stepping only and
   including process start-up.
3. **Swarms** (``--swarm``): at 5, 30 and 100 agents (lattice, k-nearest
   k = 6, infinite, 20 lockstep steps), the start-up (from ``python -m launch`` to
   every liveliness token seen by a client here), the PSS of each agent
   (``psutil`` ``memory_full_info().pss``, sampled at the second step), the
   per-step wall time against the ideal (the agents' compute CPU per step divided by
   the cores) measured two ways: replayed from the record in this process after the
   run (``time.process_time``: the controller hot in one process, at another moment
   of a machine whose speed drifts), and in the run (each agent's own
   ``time.thread_time`` around its controller calls, printed in its exit line: the
   same moments as the wall time, in processes that share the cores), and the CPU
   the world and the agents used per step (where the rest goes). Baseline in the
   same run: each agent started by its own ``exec`` (``--no-zygote``) at 5 and 30
   agents.
4. **Inbox** (``--inbox``, this section only): 30 agent-like processes (a session,
   an agent's three declarations, a pure-Python loop in the main thread) deliver
   their inbox through zenoh-python's indirect callbacks (``protocol.node``) or,
   the baseline, through a channel and a pump thread per declaration; rounds
   alternate in one run; the work done per second and the voluntary context
   switches per second.

5. **Viewing cost** (``--viewing``, this section only): what ``run.mcap`` and a live
   viewer cost the 60 s ``pentagon-infinite`` lockstep episode. MCAP writing: the CPU
   time of writing the episode's record through the world's own channel functions
   (``viewing.export``, the same calls the world makes per line) over the episode's
   stepping wall time (target ≤ 3 %), and end to end, the stepping wall with
   ``run.mcap`` against ``--no-mcap``. Viewer: the stepping wall with ``--view`` and a
   Foxglove WebSocket client subscribed to every channel, against no viewer (target
   ≤ 5 %), and the viewer process's CPU time (psutil) per stepping second. Episodes
   alternate (no-mcap, mcap, viewer; the next repetition in reverse order) ``--reps``
   times; medians over the repetitions and their ratios. **The machine's speed
   drifts** (the same bit-identical lockstep episode by tens of per cent within
   minutes, docs/benchmarks.md, the agents' pure compute moving with it), which blurs ratios
   between episodes by more than the 3-5 % to be shown. The figure that the drift does
   not blur: **within one run**, a viewed episode whose viewer process is stopped
   (SIGSTOP) and resumed every ``TOGGLE_S`` s, the mean step with the viewer (and its
   client) running against the steps while it is stopped, plus the CPU share the
   world spends encoding record lines for viewers (it does so in both phases).

Per-step wall times of the runtime are the intervals between consecutive
``{ns}/world/state`` samples (one per step), received by a Zenoh client of this
process; it is opened after the launcher is started (never fork with a session open).

The package, one module per benchmark (each section of ``python -m experiments.bench`` and
the benchmarks with their own command):

    cli.py          ``python -m experiments.bench [--quick] [--json] [--viewing|--inbox|--swarm]``
    runtime.py      sections 1-2: ``StateClock``, ``runtime_episode``, the in-process baseline
    swarm.py        section 3 (``--swarm``)
    inbox.py        section 4 (``--inbox``); its child process is ``inbox_child.py``
    viewer.py       section 5 (``--viewing``)
    kernel.py       ``python -m experiments.bench.kernel``: one correction's cost in M (the
                    controller kernels)
    world_step.py   ``python -m experiments.bench.world_step``: the world's per-step cost at
                    100 and 1,000 robots
    ros2_delay.py   ``python -m experiments.bench.ros2_delay``: the ROS 2 backend's pose -> Twist
                    delay

This file imports nothing: ``inbox_child`` processes start from it by the dozen.
"""
