# aligntune bench file (schema 1): an EXAMPLE for a real PI E-727 (or another E-7xx) digital
# piezo controller on TCP/IP, with a SCPI power meter. Copy it and edit every value for your
# bench; check each one against the controller's manual before the first move, and start
# with `aligntune align --config C --bench YOUR.yaml --dry-run`.
schema_version: 1
name: pi-e727-lab-3
visa_library: "@py"
piezo:
  driver: gcs                    # PI GCS through PIPython (pip install 'aligntune[hardware]')
  host: 192.168.0.27             # the controller's IP address (PIMikroMove shows it)
  port: 50000                    # PI's GCS TCP port
  timeout_ms: 3000
  x_axis: "1"                    # the axis identifiers the controller reports (SAI?)
  y_axis: "2"
  unit: um                       # closed loop: MOV / POS? in micrometres
  controller_max: 100.0          # the stage's closed-loop travel (e.g. P-620.2CD: 50 um)
  hard_limit: 25.0               # never command more: offset 10 um + the card's 15 um flexure
  servo_on: true                 # switch closed loop on when opening; false: refuse if off
  on_target_timeout_s: 1.0       # a move that is not on target by then is a fault
  on_target_poll_s: 0.0005
  position_tolerance: 0.005      # um: the sensor noise of the stage, with margin
  settle_s: 0.0                  # ONT? already waits for the settling window
meter:
  resource: TCPIP::192.168.0.40::5025::SOCKET   # e.g. a Keysight N7744A
  idn_query: "*IDN?"
  wavelength_nm: 1550.0
  averaging_count: 10
  timeout_ms: 2000
  retries: 1
axes:                            # stage volts (0-120 V = 15 um) to controller um: 0.125 um/V
  x: {channel: x, min_v: 0.0, max_v: 120.0, scale: 0.125, offset_v: 10.0}   # offset in um
  y: {channel: y, min_v: 0.0, max_v: 120.0, scale: 0.125, offset_v: 10.0}
