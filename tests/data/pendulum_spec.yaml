# The spec make-fixtures.sh simulates, and the import tests read its output back as recorded data.
name: pendulum_fixture
plant: {kind: pendulum}
data: {source: simulate, samples: 200, dt: 0.02}
