# aligntune bench file (schema 1): the card emulator.
# Start it with:  aligntune emulate --scenario scan_01_x060_y060 --port 5025
# then:           aligntune align --config runs/exports/fix_grad-HS-H.yaml --bench docs/benches/emulator.yaml
# The emulator serves the piezo controller and the power meter on one port;
# each instrument gets its own connection.
schema_version: 1
name: emulator
visa_library: "@py"              # pyvisa-py
piezo:
  resource: TCPIP::127.0.0.1::5025::SOCKET
  read_termination: "\n"
  write_termination: "\n"
  idn_query: "id?"
  controller_max_v: 150.0        # the emulated controller's limit
  hard_limit_v: 120.0            # the card's piezo travel: never command more
  settle_s: 0.0
  readback_tolerance_v: 0.15     # readback shows 0.1 V, setpoints 0.001 V
  timeout_ms: 1000
  retries: 0                     # a fault stops the run (tests count on it)
meter:
  resource: TCPIP::127.0.0.1::5025::SOCKET
  read_termination: "\n"
  write_termination: "\n"
  idn_query: "*IDN?"
  wavelength_nm: 1550.0
  averaging_count: 10
  timeout_ms: 1000
  retries: 0
axes:
  x: {channel: x, min_v: 0.0, max_v: 120.0}
  y: {channel: y, min_v: 0.0, max_v: 120.0}
