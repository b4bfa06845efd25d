// The plan viewer: the structure coloured by per-facet coverage or GSD, skeleton, viewpoints, the flown
// path, and the world around it (surroundings.js). Colours and the initial view are the PNG preview's
// (api/render.py).
import * as THREE from '/static/vendor/three.bundle.min.js';
import { api, ApiError, downloadLink, duration, el, metres, pct } from '/static/common.js';
import * as world from '/static/surroundings.js';

const COVERED = 0x2ea043, UNCOVERED = 0xd63031, UNKNOWN = 0x969696;
// GSD ramp, fine to coarse: matplotlib's plasma (perceptually even, readable without colour vision);
// no green or red, so it never reads as covered / uncovered
const GSD_RAMP = [0x0d0887, 0x6a00a8, 0xb12a90, 0xe16462, 0xfca636, 0xf0f921];
const NO_PHOTO = 0xb4b4b4;
const SORTIE_COLOURS = [0x1f77b4, 0x9467bd, 0x17becf, 0xff7f0e, 0x8c564b, 0xe377c2];
const GAP_FILL = 0x4d5566, VIEWPOINT = 0xffc400, DETOUR = 0xff7f0e, SKELETON = 0x282828, TRANSIT = 0x9aa3b2;
const AZIMUTH_DEG = -60, ELEVATION_DEG = 25;     // render.py's fixed oblique view
const POLL_MS = 1000;

const planId = decodeURIComponent(location.pathname.split('/')[2]);
const $ = (id) => document.getElementById(id);

function setState(state, text) {
  document.body.dataset.state = state;
  if (text !== undefined) $('status').textContent = text;
}

async function main() {
  let plan;
  // while queued or running: progress, then the result without a reload
  for (;;) {
    plan = await api(`/plans/${encodeURIComponent(planId)}`);
    $('title').textContent = plan.mesh.filename;
    document.title = `${plan.mesh.filename} – plan viewer`;
    if (plan.status !== 'queued' && plan.status !== 'running') break;
    setState('progress', plan.status === 'queued' ? 'Queued' : 'Planning…');
    $('progress').hidden = false;
    $('progress-bar').style.width = `${plan.progress.percent}%`;
    $('progress-text').textContent = `${plan.progress.stage}: ${plan.progress.percent.toFixed(0)} %`;
    await new Promise((r) => setTimeout(r, POLL_MS));
  }
  $('progress').hidden = true;
  if (plan.status !== 'succeeded') {
    const why = plan.error ? `${plan.error.message} (${plan.error.code})` : 'The plan was canceled.';
    throw new ApiError(409, plan.error ? plan.error.code : 'plan_canceled', `Plan ${plan.status}: ${why}`);
  }
  setState('loading', 'Loading the plan…');
  const [doc, meshBuffer, coverage, gsd] = await Promise.all([
    api(plan.links.plan),
    api(plan.links.mesh, 'buffer'),
    // an older plan stored no coverage (no link): the mesh shows grey
    plan.links.coverage ? api(plan.links.coverage) : Promise.resolve(null),
    // the paper's mode (no camera) and older plans store no GSD (no link): no GSD colours
    plan.links.gsd ? api(plan.links.gsd) : Promise.resolve(null),
  ]);
  // obstacle meshes in upload order (the document's obstacles of kind mesh), as the resource links them
  const obstacles = doc.obstacles || [];
  const meshObstacles = await Promise.all((plan.links.obstacles || []).map((url) => api(url, 'buffer')));
  showStats(plan, doc, coverage);
  showSorties(doc);
  showLinks(plan);
  const view = new View($('scene'));
  view.build(doc, meshBuffer, coverage, gsd, meshObstacles, obstacles.filter((o) => o.kind !== 'mesh'));
  $('layers-section').hidden = false;
  view.render();
  setState('ready', `Succeeded ${plan.finished_at ? new Date(plan.finished_at).toLocaleString() : ''}`);
  window.viewer = view;     // for the console
  window.viewerState = view.state();    // read-only: what the page shows (the browser test reads it)
}

function statRow(table, key, label, value, text) {
  table.append(el('tr', { 'data-stat': key, 'data-value': value == null ? '' : String(value) },
    el('th', {}, label), el('td', { class: 'num' }, text)));
}

function showStats(plan, doc, coverage) {
  const s = doc.stats, t = $('stats');
  t.replaceChildren();
  statRow(t, 'coverage', 'Coverage (facets)', s.coverage,
    `${pct(s.coverage)} (${s.covered_facets ?? coverage?.covered_facets ?? '?'} / ${s.facets ?? doc.mesh.triangles})`);
  statRow(t, 'coverage_area', 'Coverage (area)', s.coverage_area, pct(s.coverage_area));
  statRow(t, 'coverage_inspectable', 'Coverage (inspectable)', s.coverage_inspectable, pct(s.coverage_inspectable));
  statRow(t, 'viewpoints', 'Viewpoints', s.viewpoints, String(s.viewpoints));
  statRow(t, 'path_length', 'Path length', s.path_length, metres(s.path_length));
  statRow(t, 'min_clearance', 'Min clearance', s.min_clearance, metres(s.min_clearance));
  if (s.sorties !== undefined) statRow(t, 'sorties', 'Sorties', s.sorties, String(s.sorties));
  statRow(t, 'flight_time_s', 'Flight time', s.flight_time_s, duration(s.flight_time_s));
  const planning = s.timings ? s.timings.total : undefined;
  statRow(t, 'planning_time_s', 'Planning time', planning, duration(planning));
  if (s.gsd_mm) {
    statRow(t, 'gsd_median', 'GSD, median', s.gsd_mm.median, `${s.gsd_mm.median.toFixed(2)} mm/px`);
    statRow(t, 'gsd_p95', 'GSD, 95th percentile', s.gsd_mm.p95, `${s.gsd_mm.p95.toFixed(2)} mm/px`);
  }
  if (s.ceiling) {
    const above = s.ceiling.ceiling_z - s.ceiling.takeoff_z;
    statRow(t, 'ceiling', 'Ceiling (above take-off)', above, `${metres(above)} (${s.ceiling.rule})`);
  }
  if (s.highest_waypoint_m != null) {
    statRow(t, 'highest_waypoint_m', 'Highest point flown', s.highest_waypoint_m, metres(s.highest_waypoint_m));
  }
  const w = $('warnings');
  w.replaceChildren(...(s.warnings.length ? s.warnings.map((m) => el('li', {}, m)) : [el('li', {}, 'none')]));
  w.dataset.count = String(s.warnings.length);
  $('stats-section').hidden = false;
}

// one row per sortie: what it flies and how long it takes
function showSorties(doc) {
  const sorties = doc.sorties || [];
  const t = $('sorties');
  t.replaceChildren(el('tr', {}, el('th', {}, '#'), el('th', {}, 'waypoints'), el('th', {}, 'photos'),
    el('th', {}, 'length'), el('th', {}, 'flight time')));
  for (const s of sorties) {
    t.append(el('tr', { 'data-sortie': String(s.index), 'data-flight-time': String(s.flight_time_s) },
      el('td', {}, String(s.index + 1)), el('td', { class: 'num' }, String(s.waypoints)),
      el('td', { class: 'num' }, String(s.photos)), el('td', { class: 'num' }, metres(s.length_m)),
      el('td', { class: 'num' }, duration(s.flight_time_s))));
  }
  $('sorties-section').hidden = sorties.length === 0;
}

function showLinks(plan) {
  const ul = $('links');
  ul.replaceChildren(
    el('li', {}, downloadLink(plan.links.plan, 'plan document (JSON)', `plan-${plan.id}.json`)),
    el('li', {}, downloadLink(plan.links.preview, 'preview (PNG)', `plan-${plan.id}.png`)),
    ...Object.entries(plan.links.exports).map(([fmt, href]) => el('li', {}, downloadLink(href, `export: ${fmt}`))));
  $('links-section').hidden = false;
}

class View {
  constructor(container) {
    this.container = container;
    this.renderer = new THREE.WebGLRenderer({ antialias: true });
    this.renderer.setPixelRatio(window.devicePixelRatio);
    this.renderer.setClearColor(0xf4f6f8);
    container.append(this.renderer.domElement);
    this.labels = new world.Labels(container);
    this.scene = new THREE.Scene();
    this.camera = new THREE.PerspectiveCamera(40, 1, 0.1, 1e6);
    this.camera.up.set(0, 0, 1);      // the plan is z up
    this.controls = new THREE.OrbitControls(this.camera, this.renderer.domElement);
    // drawn on demand: nothing moves unless the user does
    this.controls.addEventListener('change', () => this.render());
    new ResizeObserver(() => this.resize()).observe(container);
    this.layers = {};
    this.facts = {};
    this.resize();
  }

  resize() {
    const w = this.container.clientWidth || 1, h = this.container.clientHeight || 1;
    this.renderer.setSize(w, h);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.render();
  }

  render() {
    this.renderer.render(this.scene, this.camera);
    this.labels.update(this.camera, this.container.clientWidth, this.container.clientHeight);
  }

  addLayer(name, label, object, legend, on = true) {
    this.scene.add(object);
    this.layers[name] = object;
    object.visible = on;
    const box = el('input', { type: 'checkbox', checked: on });
    box.dataset.layer = name;
    box.addEventListener('change', () => { object.visible = box.checked; this.render(); });
    $('layers').append(el('label', {}, box, ' ' + label));
    for (const [colour, text, mode] of legend) {
      const li = el('li', mode ? { 'data-mode': mode } : {}, text);
      li.style.setProperty('--swatch', '#' + colour.toString(16).padStart(6, '0'));
      $('legend').append(li);
    }
    return box;
  }

  build(doc, meshBuffer, coverage, gsd, obstacleBuffers, keepOut) {
    this.scene.add(new THREE.HemisphereLight(0xffffff, 0x667788, 1.6));
    const sun = new THREE.DirectionalLight(0xffffff, 1.8);
    sun.position.set(-0.4, -0.8, 1.0);
    this.scene.add(sun);

    const structure = readMesh(meshBuffer);
    this.colours = facetColours(structure, coverage, gsd);
    const mesh = structureMesh(structure, this.colours.coverage);
    this.structure = mesh;
    mesh.geometry.computeBoundingSphere();
    const size = Math.max(mesh.geometry.boundingSphere.radius, 1);
    this.addLayer('mesh', 'Structure', mesh, coverage
      ? [[COVERED, 'covered facet', 'coverage'], [UNCOVERED, 'uncovered facet', 'coverage']]
      : [[UNKNOWN, 'facet (no coverage stored)', 'coverage']]);
    if (gsd) this.addColourChoice(doc, gsd);
    this.addLayer('skeleton', 'Skeleton', skeletonLines(doc), [[SKELETON, 'skeleton curve']]);
    const vps = viewpointMarkers(doc, size);
    this.addLayer('viewpoints', 'Viewpoints', vps, [[VIEWPOINT, 'viewpoint, line = view direction']]);
    const { group, legend } = pathLines(doc);
    this.addLayer('path', 'Flight path', group, legend);
    if (doc.takeoff) {
      this.addLayer('takeoff', 'Take-off point', world.takeoffLayer(doc, size, this.labels),
        [[world.TAKEOFF, 'take-off point']]);
      this.facts.takeoff = doc.takeoff;
    }
    // the view frames the structure and what is flown; the world around may reach farther
    const frame = new THREE.Box3().setFromObject(this.scene);
    if (obstacleBuffers.length) {
      this.addLayer('obstacles', 'Obstacles', world.obstacleLayer(obstacleBuffers, readMesh),
        [[world.OBSTACLE, `obstacle mesh (${obstacleBuffers.length})`]]);
    }
    if (keepOut.length) {
      this.addLayer('keep_out', 'Keep-out volumes', world.keepOutLayer(keepOut, this.labels),
        [[world.KEEP_OUT, `keep-out box or prism (${keepOut.length})`]]);
    }
    this.addWorld(doc, new THREE.Box3().setFromObject(this.scene), frame);
    this.frameView(frame.getBoundingSphere(new THREE.Sphere()));
  }

  // the ground and its grid, the scale bar and north, the ceiling: over everything drawn so far
  addWorld(doc, box, frame) {
    const ext = world.groundExtent(box);
    const length = world.niceLength((ext.x1 - ext.x0) / 5);
    this.addLayer('ground', 'Ground', world.groundLayer(doc, ext, length),
      [[world.GROUND, `ground (z = ${world.groundZ(doc).toFixed(2)} m), grid ${length} m`]]);
    const { group, north } = world.compassLayer(doc, length, this.labels);
    this.addLayer('compass', 'Scale bar and north', group, [[world.NORTH, north.georeferenced
      ? `north arrow (mesh +y at ${north.heading_deg}° from north), scale bar ${length} m`
      : `mesh +y arrow (no origin: no north), scale bar ${length} m`]]);
    this.facts.scaleBar = { metres: length };
    this.facts.north = north;
    const c = doc.stats.ceiling;
    if (c) {
      this.addLayer('ceiling', 'Altitude ceiling', world.ceilingLayer(doc, ext, frame, this.labels),
        [[world.CEILING, `ceiling ${(c.ceiling_z - c.takeoff_z).toFixed(1)} m above take-off (${c.rule})`],
          ...(c.structure_ceiling_z != null ? [[world.ZONE, 'structure zone ceiling (box + radius)']] : [])]);
      this.facts.ceiling = c;
    }
  }

  // the preview's oblique view, far enough to see the structure and the whole flight
  frameView(sphere) {
    const a = (AZIMUTH_DEG * Math.PI) / 180, e = (ELEVATION_DEG * Math.PI) / 180;
    const dist = (sphere.radius / Math.sin((this.camera.fov * Math.PI) / 360)) * 0.95;
    const eye = new THREE.Vector3(Math.cos(e) * Math.cos(a), Math.cos(e) * Math.sin(a), Math.sin(e));
    this.camera.position.copy(sphere.center).addScaledVector(eye, dist);
    this.camera.near = dist / 1000;
    this.camera.far = dist * 20;
    this.camera.updateProjectionMatrix();
    this.controls.target.copy(sphere.center);
    this.controls.update();
  }

  // Colour facets by: coverage (covered / uncovered) or GSD (the ramp and its legend)
  addColourChoice(doc, gsd) {
    const lo = gsd.min_mm ?? 0, hi = gsd.gsd_mm ?? gsd.max_mm ?? lo + 1;
    this.gsdRange = { min: lo, max: Math.max(hi, lo + 1e-6) };
    this.colours.gsd = gsdColours(this.colours.faces, this.colours.gsdValues, this.gsdRange);
    const choice = el('div', { class: 'colour-by' }, 'Colour facets by: ');
    for (const [mode, text] of [['coverage', 'coverage'], ['gsd', 'GSD (mm/px)']]) {
      const radio = el('input', { type: 'radio', name: 'colour-by', value: mode, checked: mode === 'coverage' });
      radio.dataset.colour = mode;
      radio.addEventListener('change', () => this.colourBy(mode));
      choice.append(el('label', {}, radio, ' ' + text));
    }
    $('layers').append(choice);
    $('gsd-legend').replaceChildren(...gsdLegend(this.gsdRange, gsd, doc));
    this.colourMode = 'coverage';
  }

  colourBy(mode) {
    this.colourMode = mode;
    const attr = this.structure.geometry.getAttribute('color');
    attr.array.set(this.colours[mode]);
    attr.needsUpdate = true;
    for (const li of $('legend').querySelectorAll('li[data-mode]')) li.hidden = li.dataset.mode !== mode;
    $('gsd-legend').hidden = mode !== 'gsd';
    this.render();
  }

  // what the page shows, for the console and the browser test (a snapshot of live getters)
  state() {
    const view = this;
    return Object.freeze({
      get layers() {
        return Object.fromEntries(Object.entries(view.layers).map(([k, o]) => [k, { visible: o.visible }]));
      },
      get colourBy() { return view.colourMode || 'coverage'; },
      get gsdRange() { return view.gsdRange || null; },
      get ceiling() { return view.facts.ceiling || null; },
      get takeoff() { return view.facts.takeoff || null; },
      get north() { return view.facts.north; },
      get scaleBar() { return view.facts.scaleBar; },
      get labels() { return view.labels.items.map((i) => ({ kind: i.node.dataset.label, text: i.node.textContent })); },
    });
  }
}

// the mesh.bin buffers: (positions, indices)
function readMesh(buffer) {
  const head = new DataView(buffer);
  const nv = head.getUint32(0, true), nf = head.getUint32(4, true);
  return { verts: new Float32Array(buffer, 8, nv * 3), faces: new Uint32Array(buffer, 8 + nv * 12, nf * 3) };
}

// IEEE 754 half floats (the /gsd encoding), little-endian, as numbers
function halfFloats(base64) {
  const bytes = Uint8Array.from(atob(base64), (c) => c.charCodeAt(0));
  const out = new Float64Array(bytes.length / 2);
  for (let i = 0; i < out.length; i++) {
    const h = bytes[2 * i] | (bytes[2 * i + 1] << 8);
    const e = (h >> 10) & 0x1f, m = h & 0x3ff, sign = h & 0x8000 ? -1 : 1;
    out[i] = sign * (e === 0 ? m * 2 ** -24 : e === 31 ? (m ? NaN : Infinity) : (1 + m / 1024) * 2 ** (e - 15));
  }
  return out;
}

// per corner colours of both modes, three corners a facet (flat facets)
function facetColours(structure, coverage, gsd) {
  const nf = structure.faces.length / 3;
  const bits = coverage ? Uint8Array.from(atob(coverage.bits), (c) => c.charCodeAt(0)) : null;
  const cov = new THREE.Color(COVERED), unc = new THREE.Color(UNCOVERED), unk = new THREE.Color(UNKNOWN);
  const out = new Float32Array(nf * 9);
  for (let f = 0; f < nf; f++) {
    const c = bits ? ((bits[f >> 3] >> (f & 7)) & 1 ? cov : unc) : unk;
    for (let k = 0; k < 3; k++) out.set([c.r, c.g, c.b], 9 * f + 3 * k);
  }
  return { coverage: out, faces: nf, gsdValues: gsd ? halfFloats(gsd.values) : null };
}

function rampColour(t) {
  const x = Math.min(Math.max(t, 0), 1) * (GSD_RAMP.length - 1), i = Math.min(Math.floor(x), GSD_RAMP.length - 2);
  return new THREE.Color(GSD_RAMP[i]).lerp(new THREE.Color(GSD_RAMP[i + 1]), x - i);
}

function gsdColours(nf, values, range) {
  const out = new Float32Array(nf * 9), none = new THREE.Color(NO_PHOTO);
  for (let f = 0; f < nf; f++) {
    const c = Number.isFinite(values[f]) ? rampColour((values[f] - range.min) / (range.max - range.min)) : none;
    for (let k = 0; k < 3; k++) out.set([c.r, c.g, c.b], 9 * f + 3 * k);
  }
  return out;
}

// the ramp as a bar with its ends and middle in mm/px, and the grey of facets no photo qualifies for
function gsdLegend(range, gsd, doc) {
  const stops = GSD_RAMP.map((c, i) => `#${c.toString(16).padStart(6, '0')} ${(100 * i) / (GSD_RAMP.length - 1)}%`);
  const bar = el('div', { class: 'ramp' });
  bar.style.setProperty('background-image', `linear-gradient(to right, ${stops.join(', ')})`);
  const tick = (v) => el('span', {}, v.toFixed(1));
  const none = el('li', { 'data-gsd': 'none' }, `no qualifying photo (${gsd.facets - gsd.qualifying_facets} facets)`);
  none.style.setProperty('--swatch', '#' + NO_PHOTO.toString(16));
  const target = gsd.gsd_mm != null ? `, target ${gsd.gsd_mm} mm/px` : '';
  return [el('p', { class: 'ramp-title' }, `finest GSD per facet, mm/px (fine to coarse${target})`), bar,
    el('div', { class: 'ramp-ticks' }, tick(range.min), tick((range.min + range.max) / 2), tick(range.max)),
    el('ul', { class: 'legend' }, none),
    el('p', { class: 'hint' }, `camera ${typeof doc.params.camera === 'string' ? doc.params.camera : 'custom'}; `
      + `a facet counts as covered with ${doc.params.min_views} qualifying photo(s)`)];
}

function structureMesh(structure, colours) {
  const { verts, faces } = structure;
  const nf = faces.length / 3;
  // one vertex per corner: colours are per facet, and flat normals show the facets
  const pos = new Float32Array(nf * 9);
  for (let f = 0; f < nf; f++) {
    for (let k = 0; k < 3; k++) {
      const v = faces[3 * f + k], o = 9 * f + 3 * k;
      pos[o] = verts[3 * v]; pos[o + 1] = verts[3 * v + 1]; pos[o + 2] = verts[3 * v + 2];
    }
  }
  const geometry = new THREE.BufferGeometry();
  geometry.setAttribute('position', new THREE.BufferAttribute(pos, 3));
  geometry.setAttribute('color', new THREE.BufferAttribute(colours.slice(), 3));
  geometry.computeVertexNormals();
  // polygon offset: lines and markers on the surface stay in front of it
  const material = new THREE.MeshLambertMaterial({ vertexColors: true, side: THREE.DoubleSide,
    polygonOffset: true, polygonOffsetFactor: 1, polygonOffsetUnits: 1 });
  return new THREE.Mesh(geometry, material);
}

function segments(points, colours) {
  const geometry = new THREE.BufferGeometry();
  geometry.setAttribute('position', new THREE.Float32BufferAttribute(points, 3));
  if (colours) geometry.setAttribute('color', new THREE.Float32BufferAttribute(colours, 3));
  return geometry;
}

function skeletonLines(doc) {
  const pts = [];
  for (const curve of doc.skeleton.curves) {
    for (let i = 0; i + 1 < curve.length; i++) pts.push(...curve[i], ...curve[i + 1]);
  }
  // seen through the structure, as the skeleton runs inside it
  const material = new THREE.LineBasicMaterial({ color: SKELETON, depthTest: false, transparent: true, opacity: 0.85 });
  const lines = new THREE.LineSegments(segments(pts), material);
  lines.renderOrder = 2;
  return lines;
}

function viewpointMarkers(doc, size) {
  const group = new THREE.Group();
  const n = doc.viewpoints.length;
  const radius = Math.max(size * 0.006, 0.05);
  const spheres = new THREE.InstancedMesh(new THREE.SphereGeometry(radius, 10, 6),
    new THREE.MeshLambertMaterial({ color: VIEWPOINT }), Math.max(n, 1));
  spheres.count = n;
  const m = new THREE.Matrix4(), dirs = [];
  const len = (doc.params.view_distance || size * 0.2) * 0.25;
  doc.viewpoints.forEach((vp, i) => {
    m.makeTranslation(vp.position[0], vp.position[1], vp.position[2]);
    spheres.setMatrixAt(i, m);
    dirs.push(...vp.position, ...vp.position.map((p, k) => p + vp.direction[k] * len));
  });
  group.add(spheres);
  group.add(new THREE.LineSegments(segments(dirs), new THREE.LineBasicMaterial({ color: 0xb38900 })));
  return group;
}

function pathLines(doc) {
  const group = new THREE.Group();
  const path = doc.path, pv = doc.path_viewpoints || [];
  const sorties = doc.sorties || [];
  const bySortie = sorties.length > 1;
  const colourOf = new Array(Math.max(path.length - 1, 0));
  const legend = [];
  if (bySortie) {
    for (const s of sorties) {
      const c = SORTIE_COLOURS[s.index % SORTIE_COLOURS.length];
      for (let j = s.path_range[0]; j < s.path_range[1] - 1; j++) colourOf[j] = c;
      legend.push([c, `sortie ${s.index + 1}`]);
    }
  } else {
    // one sortie: colour by the skeleton branch (curve) of the viewpoint flown last
    let curve = -1;
    const seen = new Set();
    for (let j = 0; j + 1 < path.length; j++) {
      if (pv[j] != null) curve = doc.viewpoints[pv[j]].curve;
      colourOf[j] = curve < 0 ? GAP_FILL : SORTIE_COLOURS[curve % SORTIE_COLOURS.length];
      seen.add(curve);
    }
    for (const c of [...seen].sort((x, y) => x - y)) {
      legend.push(c < 0 ? [GAP_FILL, 'path, gap fill'] : [SORTIE_COLOURS[c % SORTIE_COLOURS.length], `path, branch ${c}`]);
    }
  }
  const pts = [], cols = [], tmp = new THREE.Color();
  for (let j = 0; j + 1 < path.length; j++) {
    tmp.set(colourOf[j] ?? TRANSIT);
    pts.push(...path[j], ...path[j + 1]);
    cols.push(tmp.r, tmp.g, tmp.b, tmp.r, tmp.g, tmp.b);
  }
  group.add(new THREE.LineSegments(segments(pts, cols), new THREE.LineBasicMaterial({ vertexColors: true })));

  const transit = [];
  for (const s of sorties) {
    for (const way of [s.transit_in, s.transit_out]) {
      for (let i = 0; way && i + 1 < way.length; i++) transit.push(...way[i], ...way[i + 1]);
    }
  }
  if (transit.length) {
    group.add(new THREE.LineSegments(segments(transit), new THREE.LineBasicMaterial({ color: TRANSIT })));
    legend.push([TRANSIT, 'transit to and from take-off']);
  }
  // detour and connection points: path points that are not a viewpoint
  const detours = [];
  pv.forEach((v, j) => { if (v == null) detours.push(...path[j]); });
  if (detours.length) {
    group.add(new THREE.Points(segments(detours),
      new THREE.PointsMaterial({ color: DETOUR, size: 7, sizeAttenuation: false })));
    legend.push([DETOUR, 'detour / connection point']);
  }
  return { group, legend };
}

main().catch((e) => {
  console.warn('viewer:', e);     // a warning, not an error: a failed plan is an answer, not a page fault
  $('error').textContent = e instanceof ApiError ? `${e.message} (${e.code})` : `The viewer failed: ${e.message}`;
  $('error').hidden = false;
  setState('error', '');
});
