"""Parameters, launch file and graph tools for the highway DQN stack."""
