# pyvisa-sim definitions of the bench instruments, for tests/algorithms/hardware.
# piezo*: a Thorlabs MDT693-style controller on a serial port (CR terminated);
# meter*: a SCPI power meter on USB (LF terminated). The variants model faults.
spec: "1.1"

devices:
  piezo:
    eom:
      ASRL INSTR: {q: "\r", r: "\r"}
    dialogues:
      - {q: "id?", r: "MDT693B sim"}
    properties: &piezo_channels
      xvoltage:
        default: 0.0
        getter: {q: "xvoltage?", r: "[{:6.1f}]"}
        setter: {q: "xvoltage={}"}
        specs: {min: 0, max: 150, type: float}
      yvoltage:
        default: 0.0
        getter: {q: "yvoltage?", r: "[{:6.1f}]"}
        setter: {q: "yvoltage={}"}
        specs: {min: 0, max: 150, type: float}
      zvoltage:
        default: 0.0
        getter: {q: "zvoltage?", r: "[{:6.1f}]"}
        setter: {q: "zvoltage={}"}
        specs: {min: 0, max: 150, type: float}

  piezo_garbled:          # the x readback is garbage
    eom:
      ASRL INSTR: {q: "\r", r: "\r"}
    dialogues:
      - {q: "id?", r: "MDT693B garbled"}
      - {q: "xvoltage?", r: "[ ##.# ]"}
      - {q: "yvoltage?", r: "[   0.0]"}

  piezo_stuck:            # the outputs never follow the setpoint
    eom:
      ASRL INSTR: {q: "\r", r: "\r"}
    dialogues:
      - {q: "id?", r: "MDT693B stuck"}
      - {q: "xvoltage?", r: "[   0.0]"}
      - {q: "yvoltage?", r: "[   0.0]"}

  piezo_mute:             # answers nothing: every readback times out
    eom:
      ASRL INSTR: {q: "\r", r: "\r"}
    dialogues:
      - {q: "id?", r: "MDT693B mute"}

  meter:
    eom:
      USB INSTR: {q: "\n", r: "\n"}
    dialogues:
      - {q: "*IDN?", r: "Thorlabs,PM100USB,P0000001,1.0 sim"}
      - {q: "MEAS:POW?", r: "1.25E-06"}
    properties: &meter_settings
      wavelength:
        default: 1310.0
        getter: {q: "SENS:CORR:WAV?", r: "{:.6E}"}
        setter: {q: "SENS:CORR:WAV {}"}
        specs: {min: 400, max: 1800, type: float}
      averaging:
        default: 1
        getter: {q: "SENS:AVER:COUN?", r: "{:d}"}
        setter: {q: "SENS:AVER:COUN {}"}
        specs: {min: 1, max: 100000, type: int}

  meter_overrange:        # SCPI overrange
    eom:
      USB INSTR: {q: "\n", r: "\n"}
    dialogues:
      - {q: "*IDN?", r: "Thorlabs,PM100USB,P0000002,1.0 sim"}
      - {q: "MEAS:POW?", r: "9.9E37"}
    properties: *meter_settings

  meter_fixed_wavelength: # ignores SENS:CORR:WAV
    eom:
      USB INSTR: {q: "\n", r: "\n"}
    dialogues:
      - {q: "*IDN?", r: "Thorlabs,PM100USB,P0000003,1.0 sim"}
      - {q: "MEAS:POW?", r: "1.25E-06"}
      - {q: "SENS:CORR:WAV?", r: "1.310000E+03"}
      - {q: "SENS:AVER:COUN?", r: "10"}

resources:
  ASRL1::INSTR: {device: piezo}
  ASRL2::INSTR: {device: piezo_garbled}
  ASRL3::INSTR: {device: piezo_stuck}
  ASRL4::INSTR: {device: piezo_mute}
  USB0::0x1313::0x8078::P0000001::INSTR: {device: meter}
  USB0::0x1313::0x8078::P0000002::INSTR: {device: meter_overrange}
  USB0::0x1313::0x8078::P0000003::INSTR: {device: meter_fixed_wavelength}
