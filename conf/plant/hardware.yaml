# A real rig (docs/plants.md). Without one, start the emulator and give its port:
#   python -m pmoloc.plants.emulator --actuator A        # prints "PTY /dev/pts/N"
#   python run.py plant=hardware plant.port=/dev/pts/N
_target_: pmoloc.plants.hardware.build_hardware  # what builds this section (pmoloc/config/targets.py)
name: hardware
backend: serial          # serial (microcontroller, line protocol) | nidaqmx (NI DAQ, needs pmoloc[nidaq])
dt: 0.1                  # control period, s (10 Hz); at least 0.02 (a SET and a READ each)
realtime: true           # the loop learns in the background: learning never stalls control

# serial backend
port: null               # required for backend=serial: /dev/ttyACM0, /dev/ttyUSB0, COM3, /dev/pts/N
baudrate: 115200
timeout_s: 0.5           # longest wait for one reply; a timeout vents and fails the run
boot_s: 2.5              # keep retrying HELLO this long after opening (boards reset on open)
watchdog_ms: 0           # board watchdog: the rig vents by itself when no SET arrives for this
                         # long, ms -- what vents it after kill -9 or a crash. 0 = off (not sent);
                         # else >= 5 periods (500 at dt 0.1); needs firmware with WATCHDOG (serial)

# safety (every backend): vent (0 kPa) and fail the run when
safety_margin_deg: 10.0    # ... the angle leaves [x_min - margin, x_max + margin]
pressure_margin_kpa: 20.0  # ... the pressure feedback exceeds u_max + margin
stuck_steps: 10            # ... the pressure misses the command for more than this many periods
stuck_tolerance_kpa: 15.0  #     by more than this (stuck_steps: 0 disables the check)
applied_tolerance_kpa: 1.0 # ... the rig's echo of SET (OK <applied>) is further than this off
settle_s: 2.0              # reset(): vent, wait this long for the actuator to relax, then read
# every vent (a fault, the end of a run, a signal, an exit) is read back: the pressure must fall
# to safe_pressure_kpa within vent_timeout_s, else the run ends FAILED with a "DANGER:" line
safe_pressure_kpa: 5.0     # kPa: above the sensor's noise and offset (raise it for an ITV
                           # monitor: about 1 % of its full scale)
vent_timeout_s: 2.0        # s
watch_idle: true           # keep sampling and checking while the loop learns between iterations

# nidaqmx backend: the paper's NI USB-6009 driving an SMC ITV2050 proportional valve.
# These are datasheet-typical values: measure and set YOUR OWN calibrations before a run.
nidaqmx:
  device: Dev1             # the device name in NI MAX
  ao_channel: ao0          # -> ITV2050 command input
  ai_pressure_channel: ai0 # <- ITV2050 pressure monitor output
  ai_angle_channel: ai1    # <- flex sensor (voltage divider)
  terminal: RSE            # AI terminal configuration: RSE | NRSE | DIFF | PSEUDO_DIFF | DEFAULT
  ao_min_v: 0.0            # the USB-6009's AO range is 0-5 V: up to 450 kPa on a 0-10 V ITV2050
  ao_max_v: 5.0
  ai_min_v: -10.0
  ai_max_v: 10.0
  # value = gain * volts + offset, or two points {volts: [v0, v1], values: [y0, y1]}
  ao_calibration:          # command: ITV2050 voltage input, 0-10 V <-> 0-900 kPa (typical)
    volts: [0.0, 10.0]
    values: [0.0, 900.0]
  ai_pressure_calibration: # monitor: ITV20x0 analog output option, 1-5 V <-> 0-900 kPa (typical;
    volts: [1.0, 5.0]      # a 4-20 mA monitor needs a shunt resistor and its own calibration)
    values: [0.0, 900.0]
  ai_angle_calibration: null  # required for nidaqmx: your flex sensor, e.g. {volts: [1.2, 2.9], values: [0, 90]}
