// motioncal operator page: the accuracy asked of a plan, and what the plan predicts of the
// refinement (issue 13). Plain JavaScript, no build. app.js calls planAccuracyFields() when
// it builds a calibration request and showPlanAccuracy(plan) when it shows a plan.
"use strict";

// The plan request's figures (planner/bound.py): key, name on the page, unit.
const PLAN_ACCURACY_FIGURES = [
  ["rotation_deg", "hand-eye rotation", "deg"],
  ["camera_centre_mm", "camera centre (TCP frame)", "mm"],
  ["fx_pct", "fx", "%"],
];

// The plan request's "accuracy" as typed ("0.1deg,1mm,0.2%": the service parses and checks
// it, and names it in its error); nothing when the field is empty.
function planAccuracyFields() {
  const text = document.getElementById("plan-accuracy").value.trim();
  return text ? { accuracy: text } : {};
}

function accuracyCell(row, text, cls) {
  const td = document.createElement("td");
  td.textContent = text;
  if (cls) td.className = cls;
  row.appendChild(td);
}

// The predicted 1-sigma of the refinement (its Cramér-Rao bound on the planned poses), the
// goal and its ratio, and the fewest-views search's outcome.
function showPlanAccuracy(plan) {
  const predicted = (plan && plan.predicted) || {};
  const bound = predicted.refinement_bound;
  const search = predicted.accuracy;
  const block = document.getElementById("plan-accuracy-out");
  const body = document.getElementById("plan-accuracy-rows");
  body.innerHTML = "";
  block.hidden = !bound;
  if (!bound) return;
  const goal = (search && search.goal) || {};
  for (const [key, name, unit] of PLAN_ACCURACY_FIGURES) {
    const row = document.createElement("tr");
    const th = document.createElement("th");
    th.textContent = name;
    row.appendChild(th);
    accuracyCell(row, Number(bound[key]).toPrecision(3), "num");
    accuracyCell(row, unit);
    const asked = goal[key];
    const met = asked === undefined ? "" : bound[key] <= asked ? "reached" : "not reached";
    accuracyCell(row, asked === undefined ? "" : `goal ${asked} ${unit}: ${met}`, "muted");
    body.appendChild(row);
  }
  const note = document.getElementById("plan-accuracy-note");
  const noise = `at ${predicted.noise_px} px of tracking noise`;
  if (!search) note.textContent = `for the ${plan.poses.length} views asked, ${noise}`;
  else if (search.reached) note.textContent = `the fewest views that reach the goal: ${search.views}, ${noise}`;
  else note.textContent = `no plan within the workspace reaches the goal; the best has ${search.views} views (${noise}; see the reasons above)`;
}
