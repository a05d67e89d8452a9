within ;
package NsomoCosim "Momentum observers of the external joint torque (GM, SOMO, NSOMO) and the paper's 2-DOF arm"

  connector RealInput = input Real "'input Real' as connector, as Modelica.Blocks.Interfaces.RealInput (MSL 4.0)"
    annotation(Icon(graphics = {Polygon(points = {{-100, 100}, {100, 0}, {-100, -100}, {-100, 100}},
      lineColor = {0, 0, 127}, fillColor = {0, 0, 127}, fillPattern = FillPattern.Solid)}));
  connector RealOutput = output Real "'output Real' as connector, as Modelica.Blocks.Interfaces.RealOutput (MSL 4.0)"
    annotation(Icon(graphics = {Polygon(points = {{-100, 100}, {100, 0}, {-100, -100}, {-100, 100}},
      lineColor = {0, 0, 127}, fillColor = {255, 255, 255}, fillPattern = FillPattern.Solid)}));

  function constantRate "Constant-rate reaching law, eq. (9): dS/dt = -k sgn(S)"
    input Real S;
    input Real k "rate, k > 0";
    output Real dS;
  algorithm
    dS := -k * sign(S);
  end constantRate;

  function exponentialRate "Exponential reaching law, eq. (11)/(20): dS/dt = -eps sgn(S) - k S"
    input Real S;
    input Real eps "switching gain, eps > 0";
    input Real k "proportional gain, k > 0 (1/s)";
    output Real dS;
  algorithm
    dS := -eps * sign(S) - k * S;
  end exponentialRate;

  function powerRate "Power-rate reaching law PRRL: dS/dt = -k |S|^a sgn(S), 0 < a < 1"
    input Real S;
    input Real k "k > 0";
    input Real a "0 < a < 1";
    output Real dS;
  algorithm
    dS := -k * abs(S) ^ a * sign(S);
  end powerRate;

  function doublePowerRate "Double power-rate reaching law DPRRL, eq. (16)"
    input Real S;
    input Real k1 "near-field gain, k1 > 0";
    input Real k2 "far-field gain, k2 > 0";
    input Real beta "0 < beta < 1";
    output Real dS;
  algorithm
    dS := -(k1 * abs(S) ^ (1 - beta) + k2 * abs(S) ^ (1 + beta)) * sign(S);
  end doublePowerRate;

  function nrl "New reaching law NRL, eq. (17): the rate dS/dt prescribed for the sliding variable S"
    input Real S;
    input Real k "gain, k > 0";
    input Real mu "0 < mu < 1";
    input Real alpha "alpha > 0";
    input Real beta "0 < beta < 1";
    input Real k2 "far-field weight, k2 > 0 (eq. 18: 1)";
    output Real dS;
  algorithm
    dS := -k / (mu + (1 - mu) * exp(-alpha * abs(S))) * (abs(S) ^ (1 - beta) + k2 * abs(S) ^ (1 + beta)) * sign(S);
  end nrl;

  model ReachingLaws "The reaching laws of Section 3 side by side: each output is the rate dS/dt of its law at S"
    parameter Real k = 15.0 "eq. (9), (11), PRRL and NRL gain";
    parameter Real eps = 1.0 "eq. (11) switching gain";
    parameter Real a = 0.5 "PRRL power";
    parameter Real k1 = 15.0 "DPRRL near-field gain";
    parameter Real k2 = 1.0 "DPRRL and NRL far-field weight";
    parameter Real mu = 0.6 "NRL";
    parameter Real alpha = 10.0 "NRL";
    parameter Real beta_ = 0.4 "DPRRL and NRL power";
    input Real S "sliding variable";
    output Real constant_rate "eq. (9)";
    output Real exponential "eq. (11)";
    output Real power_rate "PRRL";
    output Real double_power_rate "DPRRL, eq. (16)";
    output Real nrl_rate "NRL, eq. (17)";
  equation
    constant_rate = constantRate(S, k);
    exponential = exponentialRate(S, eps, k);
    power_rate = powerRate(S, k, a);
    double_power_rate = doublePowerRate(S, k1, k2, beta_);
    nrl_rate = nrl(S, k, mu, alpha, beta_, k2);
  end ReachingLaws;

  model GM "Generalized momentum observer, eq. (14): tau_ext = K (p - p_hat)"
    parameter Integer n = 2 "joints";
    parameter Real K[n] = fill(7.5, n) "gain (1/s), Table 1";
    RealInput tau[n] "joint torque (N.m)";
    RealInput p[n] "momentum M(q) dq (N.m.s)";
    RealInput beta[n] "g(q) - C(q, dq)^T dq (N.m)";
    RealInput rho[n] "known internal disturbance (N.m), eq. (4)";
    RealOutput tau_ext[n] "estimated external torque r (N.m)";
    Real p_hat[n] "momentum estimate (N.m.s)";
  initial equation
    for i in 1:n loop
      p_hat[i] = p[i] "start at the measured momentum: tau_ext(0) = 0, as the FMU and the Python observer";
    end for;
  equation
    for i in 1:n loop
      tau_ext[i] = K[i] * (p[i] - p_hat[i]);
      der(p_hat[i]) = tau[i] - beta[i] + tau_ext[i] - rho[i];
    end for;
  end GM;

  model SOMO "Super-twisting sliding-mode momentum observer, eq. (15); the estimate is sigma"
    parameter Integer n = 2 "joints";
    parameter Real T[n] = fill(10.0, n) "square-root gain, Table 1";
    parameter Real Q[n] = fill(20.0, n) "integral gain (N.m/s), Table 1";
    RealInput tau[n] "joint torque (N.m)";
    RealInput p[n] "momentum M(q) dq (N.m.s)";
    RealInput beta[n] "g(q) - C(q, dq)^T dq (N.m)";
    RealInput rho[n] "known internal disturbance (N.m), eq. (4)";
    RealOutput tau_ext[n] "estimated external torque sigma (N.m)";
    RealOutput u[n] "full correction T |p~|^(1/2) sgn p~ + sigma (N.m)";
    Real p_hat[n] "momentum estimate (N.m.s)";
    Real sigma[n](each start = 0, each fixed = true) "integral state (N.m)";
  initial equation
    for i in 1:n loop
      p_hat[i] = p[i] "start at the measured momentum, as the FMU and the Python observer";
    end for;
  equation
    for i in 1:n loop
      u[i] = T[i] * sqrt(abs(p[i] - p_hat[i])) * sign(p[i] - p_hat[i]) + sigma[i];
      der(p_hat[i]) = tau[i] - beta[i] + u[i] - rho[i];
      der(sigma[i]) = Q[i] * sign(p[i] - p_hat[i]);
      tau_ext[i] = sigma[i];
    end for;
  end SOMO;

  model NSOMO "Novel sliding-mode momentum observer on the NRL, eqs. (17)-(18) (eq. 18: k2 = 1)"
    parameter Integer n = 2 "joints";
    parameter Real k[n] = fill(15.0, n) "gain, Table 1";
    parameter Real mu[n] = fill(0.6, n) "Table 1";
    parameter Real alpha[n] = fill(10.0, n) "1/(N.m.s), Table 1";
    parameter Real beta_[n] = fill(0.4, n) "the NRL's beta (named beta_: beta is the input g - C^T dq)";
    parameter Real k2[n] = fill(1.0, n) "far-field weight";
    RealInput tau[n] "joint torque (N.m)";
    RealInput p[n] "momentum M(q) dq (N.m.s)";
    RealInput beta[n] "g(q) - C(q, dq)^T dq (N.m)";
    RealInput rho[n] "known internal disturbance (N.m), eq. (4)";
    RealOutput tau_ext[n] "estimated external torque r = -NRL(p~) (N.m)";
    Real p_hat[n] "momentum estimate (N.m.s)";
  initial equation
    for i in 1:n loop
      p_hat[i] = p[i] "start at the measured momentum: tau_ext(0) = 0, as the FMU and the Python observer";
    end for;
  equation
    for i in 1:n loop
      tau_ext[i] = -nrl(p[i] - p_hat[i], k[i], mu[i], alpha[i], beta_[i], k2[i]);
      der(p_hat[i]) = tau[i] - beta[i] + tau_ext[i] - rho[i];
    end for;
  end NSOMO;

  model TVDT "Time-varying dynamic threshold, eqs. (43)-(46): the envelope [delta - v_lower, delta + v_upper]"
    parameter Integer n = 2 "joints";
    parameter Real theta[n, 5] = zeros(n, 5) "coefficients b_0 .. b_4 of eq. (44) per joint (N.m per feature unit)";
    parameter Real v_upper[n] = fill(1.0, n) "upper margin v_i1 (N.m), eq. (46)";
    parameter Real v_lower[n] = fill(1.0, n) "lower margin v_i2 (N.m), eq. (46)";
    parameter Real gamma = 0.5 "gamma of exp(-gamma dq^2), eq. (43) (s2/rad2)";
    parameter Real w_min[n, 5] = fill(-1e300, n, 5) "lower end of each feature's identified range";
    parameter Real w_max[n, 5] = fill(1e300, n, 5) "upper end of each feature's identified range";
    RealInput q[n] "joint position (rad)";
    RealInput dq[n] "joint velocity (rad/s)";
    RealInput ddq[n] "joint acceleration (rad/s2)";
    RealOutput lower[n] "delta_L (N.m)";
    RealOutput upper[n] "delta_U (N.m)";
  protected
    Real delta[n] "eq. (44): theta W, the features W = [|ddq|, dq^2, |q|, exp(-gamma dq^2), sgn|dq|] clipped";
  equation
    for i in 1:n loop
      delta[i] = theta[i, 1] * min(max(abs(ddq[i]), w_min[i, 1]), w_max[i, 1])
        + theta[i, 2] * min(max(dq[i] ^ 2, w_min[i, 2]), w_max[i, 2])
        + theta[i, 3] * min(max(abs(q[i]), w_min[i, 3]), w_max[i, 3])
        + theta[i, 4] * min(max(exp(-gamma * dq[i] ^ 2), w_min[i, 4]), w_max[i, 4])
        + theta[i, 5] * min(max(abs(sign(dq[i])), w_min[i, 5]), w_max[i, 5]);
      lower[i] = delta[i] - v_lower[i];
      upper[i] = delta[i] + v_upper[i];
    end for;
  end TVDT;

  model TwoLinkArm "The paper's 2-DOF arm, eqs. (51)-(52) (point masses), with the Section 5 disturbance"
    parameter Real m1 = 0.55 "kg";
    parameter Real m2 = 0.55 "kg";
    parameter Real rc1 = 0.18 "m";
    parameter Real rc2 = 0.18 "m";
    parameter Real r1 = 0.36 "m";
    parameter Real g = 9.81 "m/s2";
    parameter Real amplitude = 5.0 "disturbance amplitude (N.m)";
    parameter Real omega = 1.0 "disturbance frequency (rad/s)";
    parameter Boolean disturbance = true "apply tau_ext = [a sin(w t), a sgn(sin(w t))]";
    RealInput tau[2] "joint torque (N.m)";
    RealOutput q[2](each start = 0, each fixed = true) "joint position (rad)";
    RealOutput dq[2](each start = 0, each fixed = true) "joint velocity (rad/s)";
    RealOutput tau_ext[2] "external torque applied (N.m)";
  protected
    Real ddq[2] "joint acceleration (rad/s2)";
  equation
    der(q[1]) = dq[1];
    der(q[2]) = dq[2];
    der(dq[1]) = ddq[1];
    der(dq[2]) = ddq[2];
    tau_ext[1] = if disturbance then amplitude * sin(omega * time) else 0;
    tau_ext[2] = if disturbance then amplitude * sign(sin(omega * time)) else 0;
    // eq. (51): M(q) ddq + C(q, dq) dq + g(q) = tau + tau_ext, with eq. (52)'s
    // a = m1 rc1^2 + m2 (r1^2 + rc2^2), b = m2 r1 rc2, d = m2 rc2^2, g1 = (m1 rc1 + m2 r1) g, g2 = m2 rc2 g
    (m1 * rc1 ^ 2 + m2 * (r1 ^ 2 + rc2 ^ 2) + 2 * m2 * r1 * rc2 * cos(q[2])) * ddq[1]
      + (m2 * rc2 ^ 2 + m2 * r1 * rc2 * cos(q[2])) * ddq[2]
      - m2 * r1 * rc2 * sin(q[2]) * dq[2] * (2 * dq[1] + dq[2])
      + (m1 * rc1 + m2 * r1) * g * cos(q[1]) + m2 * rc2 * g * cos(q[1] + q[2]) = tau[1] + tau_ext[1];
    (m2 * rc2 ^ 2 + m2 * r1 * rc2 * cos(q[2])) * ddq[1] + m2 * rc2 ^ 2 * ddq[2]
      + m2 * r1 * rc2 * sin(q[2]) * dq[1] ^ 2 + m2 * rc2 * g * cos(q[1] + q[2]) = tau[2] + tau_ext[2];
  end TwoLinkArm;
  annotation(Documentation(info="<html><p>The continuous-time models of nsomo-cosim (equation numbers are those of
  <i>A Novel Sliding Mode Momentum Observer for Collaborative Robot Collision Detection</i>). Signal names are the
  observer FMU's: inputs <code>tau[n]</code>, <code>p[n]</code>, <code>beta[n]</code>, <code>rho[n]</code>,
  output <code>tau_ext[n]</code>, with <code>beta = g(q) - C(q, dq)^T dq</code> and <code>p = M(q) dq</code>, so
  that <code>der(p) = tau - beta + tau_ext</code> (eq. 13). Integrated by explicit Euler at the sample time, each
  observer is the package's discrete update (discretization = \"euler\"); nsomo_cosim.modelica compiles these
  models through pymoca to CasADi and tests that equality.</p></html>"));
end NsomoCosim;
