from pmoloc.errors import ConfigError
from pmoloc.types import ANGLE, Decision


class Mine:
    """A linear feed-forward plus PI feedback on the angle error."""

    def __init__(self, gain: float, integral_gain: float = 0.0, *, actuator, dt: float, name: str):
        if gain < 0:
            raise ConfigError("controller.gain", f"must be >= 0, got {gain}")
        self.name, self.actuator, self.dt = name, actuator, dt
        self.gain, self.ki, self.integral = gain, integral_gain, 0.0

    def learn(self, X, U, Y):  # nothing to learn
        pass

    def begin_iteration(self, reference):
        pass

    def act(self, x, r):
        a, error = self.actuator, r - x[ANGLE]
        self.integral += self.ki * error * self.dt
        u_ff = a.u_min + (r - a.x_min) / (a.x_max - a.x_min) * (a.u_max - a.u_min)
        u = min(max(u_ff + self.gain * error + self.integral, a.u_min), a.u_max)
        return Decision(u=float(round(u)), u_opt=u_ff)
