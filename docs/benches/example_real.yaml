# aligntune bench file (schema 1) for real instruments: a Thorlabs MDT693B 3-channel
# piezo controller on a USB-serial port and a Thorlabs PM100USB power meter.
# Check every value against your bench before the first run:
#   aligntune align --config runs/exports/fix_grad-HS-H.yaml --bench this.yaml --dry-run
# prints the limits and the first moves the config would make, and moves nothing.
schema_version: 1
name: probe-station-1
visa_library: "@py"              # pyvisa-py; "" for NI-VISA / Keysight VISA
piezo:
  # MDT693B on USB: a virtual COM port (Linux /dev/ttyUSB0 = ASRL/dev/ttyUSB0::INSTR).
  resource: ASRL/dev/ttyUSB0::INSTR
  baud_rate: 115200
  read_termination: "\r"
  write_termination: "\r"
  # Echo off, so a set command gets no reply and a query one line such as "[  24.7]".
  init_commands: ["echo=0"]
  idn_query: "id?"
  controller_max_v: 150.0        # the front-panel limit switch (75, 100 or 150 V)
  hard_limit_v: 120.0            # the tuner never commands more: below the switch
  settle_s: 0.005                # after writing X and Y, before reading back
  readback_tolerance_v: 0.15     # the display shows 0.1 V; the DAC takes 0.001 V
  timeout_ms: 500
  retries: 1                     # one more try of a query that timed out or was garbled
meter:
  # PM100USB (USBTMC): vendor 0x1313, product 0x8072; the serial is on its label.
  resource: USB0::0x1313::0x8072::P2000000::INSTR
  read_termination: "\n"
  write_termination: "\n"
  idn_query: "*IDN?"
  wavelength_nm: 1550.0          # SENS:CORR:WAV, verified after setting
  averaging_count: 10            # SENS:AVER:COUN (about 3 ms per sample on a PM100)
  max_power_w: 0.01              # a reading above 10 mW is a fault (overrange, unit mix-up)
  negative_floor_w: 1.0e-9       # a zeroed meter's dark offset reads as 0 W
  timeout_ms: 2000
  retries: 1
axes:
  # Which controller channel moves the fibre along the card's X and Y.
  # controller_v = offset_v + scale * stage_v (stage frame: 0-120 V = 15 um).
  x: {channel: x, min_v: 0.0, max_v: 120.0, offset_v: 0.0, scale: 1.0}
  y: {channel: y, min_v: 0.0, max_v: 120.0, offset_v: 0.0, scale: 1.0}
