# aligntune bench file (schema 1): the card emulator with a PI GCS piezo controller.
# Start it with:  aligntune emulate --scenario scan_01_x060_y060 --port 5026 --piezo gcs
# then:           aligntune align --config runs/exports/fix_grad-HS-H.yaml --bench docs/benches/emulator_gcs.yaml
# The piezo is driven through PIPython's own TCP client (GCSDevice over PISocket, no DLL);
# the power meter (SCPI) is on the same port, on its own connection.
schema_version: 1
name: emulator-gcs
visa_library: "@py"              # pyvisa-py, for the meter
piezo:
  driver: gcs                    # PI GCS 2 through PIPython (aligntune[hardware])
  host: 127.0.0.1
  port: 5026
  timeout_ms: 2000
  x_axis: "1"                    # GCS axis identifiers
  y_axis: "2"
  unit: um                       # closed-loop positions in micrometres
  controller_max: 15.0           # the emulated axes travel 0-15 um
  hard_limit: 15.0               # never command more
  servo_on: true                 # switch the servos on when opening (SVO 1 1 2 1)
  on_target_timeout_s: 2.0
  on_target_poll_s: 0.001
  position_tolerance: 0.001      # um; POS? answers 1 pm digits
meter:
  resource: TCPIP::127.0.0.1::5026::SOCKET
  read_termination: "\n"
  write_termination: "\n"
  idn_query: "*IDN?"
  wavelength_nm: 1550.0
  averaging_count: 10
  timeout_ms: 1000
  retries: 0
axes:                            # stage volts (0-120 V = 15 um) to controller um: x 0.125
  x: {channel: x, min_v: 0.0, max_v: 120.0, scale: 0.125}
  y: {channel: y, min_v: 0.0, max_v: 120.0, scale: 0.125}
