// rtlib pages: turn a click on a coverage map into a state, and auto-submit selects.
// No data is fetched here; every page is rendered by the server.
"use strict";

function clickedState(svg, event) {
  // pixel → data on the two projected axes, with the map's own linear scale
  const m = JSON.parse(svg.dataset.map);
  const pt = svg.createSVGPoint();
  pt.x = event.clientX;
  pt.y = event.clientY;
  const p = pt.matrixTransform(svg.getScreenCTM().inverse());
  if (p.x < m.px0 || p.x > m.px1 || p.y > m.py0 || p.y < m.py1) return null;
  const x = m.xlo + (p.x - m.px0) / (m.px1 - m.px0) * (m.xhi - m.xlo);
  const y = m.ylo + (p.y - m.py0) / (m.py1 - m.py0) * (m.yhi - m.ylo);
  return [x, y];
}

function round(v) {
  return Number(v.toPrecision(4));
}

function pickFromMap(svg, event) {
  const ax = Number(svg.dataset.ax), ay = Number(svg.dataset.ay);
  const target = event.target.closest("circle.point");
  const form = document.getElementById("query-form");
  let state;
  if (target && !target.closest("a")) {
    state = JSON.parse(target.dataset.state);  // a stored x₀, exactly
  } else if (!target) {
    const xy = clickedState(svg, event);
    if (xy === null) return;
    if (form) {
      state = Array.from(form.querySelectorAll("input[name=state]"), (i) => i.value);
    } else {
      state = JSON.parse(svg.dataset.center);
    }
    state[ax] = round(xy[0]);
    state[ay] = round(xy[1]);
  } else {
    return;  // a linked mark: the link opens its trajectory
  }
  if (form) {
    const inputs = form.querySelectorAll("input[name=state]");
    state.forEach((v, i) => { inputs[i].value = v; });
    form.submit();
  } else if (svg.dataset.pickUrl) {
    const q = new URLSearchParams();
    state.forEach((v) => q.append("state", v));
    q.append("ax", ax);
    q.append("ay", ay);
    window.location.assign(svg.dataset.pickUrl + "?" + q.toString());
  }
}

document.addEventListener("DOMContentLoaded", () => {
  for (const svg of document.querySelectorAll("svg.map")) {
    svg.addEventListener("click", (event) => pickFromMap(svg, event));
  }
  for (const form of document.querySelectorAll("form[data-autosubmit]")) {
    for (const sel of form.querySelectorAll("select")) {
      sel.addEventListener("change", () => form.submit());
    }
  }
});
