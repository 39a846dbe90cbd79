"""The world: the stochastic unicycles (or ROS 2 robots), what each robot senses, the step loop, the record and its metrics. Never imports the agents."""
