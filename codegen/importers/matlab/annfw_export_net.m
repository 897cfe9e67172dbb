function annfw_export_net(net, filename, opts)
%ANNFW_EXPORT_NET  Write a MATLAB shallow network to JSON for "annfw import".
%
%   annfw_export_net(net, 'model.json')
%   annfw_export_net(net, 'model.json', opts)
%
%   net is a network of the Deep Learning Toolbox (fitnet, feedforwardnet,
%   narxnet open or closed loop, after train), or a struct that carries the
%   same fields: numInputs, numLayers, inputs{j} (size, processFcns,
%   processSettings, optional name and feedbackOutput), layers{i} (size,
%   transferFcn), b{i}, IW{i,j}, LW{i,k}, inputConnect, layerConnect,
%   outputConnect, biasConnect, inputWeights{i,j}.delays,
%   layerWeights{i,k}.delays and outputs{i} (processFcns, processSettings,
%   optional feedbackMode) of the output layer.
%
%   opts (optional struct): name (a C identifier for the model),
%   sample_time_s (the sample time of a narxnet), input_names and
%   output_names (cell arrays of signal names, one per input or output
%   element).
%
%   The file's layout, "annfw-matlab-net/1", is in docs/importing.md: the
%   fields above under the same names, indices 1-based as in MATLAB, every
%   weight matrix as a list of rows, every vector as a list, and every number
%   with 17 significant digits (it reads back to the same double).
%   Runs under MATLAB and GNU Octave (no toolbox needed to write the file).

if nargin < 3
  opts = struct();
end

doc = struct();
doc.format = 'annfw-matlab-net/1';
doc.name = getf(net, 'name', '');
if isfield(opts, 'name')
  doc.name = opts.name;
end
if isfield(opts, 'sample_time_s')
  doc.sample_time_s = opts.sample_time_s;
end
if isfield(opts, 'input_names')
  doc.input_names = opts.input_names;
end
if isfield(opts, 'output_names')
  doc.output_names = opts.output_names;
end
doc.numInputs = net.numInputs;
doc.numLayers = net.numLayers;
doc.inputConnect = rows_of(double(net.inputConnect));
doc.layerConnect = rows_of(double(net.layerConnect));
doc.outputConnect = vec(double(net.outputConnect));
doc.biasConnect = vec(double(getf(net, 'biasConnect', ones(net.numLayers, 1))));

inputs = cell(1, net.numInputs);
for j = 1:net.numInputs
  in = net.inputs{j};
  s = struct();
  s.name = getf(in, 'name', '');
  s.size = in.size;
  s.processFcns = cellstr_of(getf(in, 'processFcns', {}));
  s.processSettings = settings_of(getf(in, 'processSettings', {}));
  s.feedbackOutput = vec(getf(in, 'feedbackOutput', []));
  inputs{j} = s;
end
doc.inputs = inputs;

layers = cell(1, net.numLayers);
biases = cell(1, net.numLayers);
for i = 1:net.numLayers
  s = struct();
  s.size = net.layers{i}.size;
  s.transferFcn = net.layers{i}.transferFcn;
  layers{i} = s;
  if doc.biasConnect{i}
    biases{i} = vec(net.b{i});
  else
    biases{i} = {};
  end
end
doc.layers = layers;
doc.biases = biases;

iw = {};
for i = 1:net.numLayers
  for j = 1:net.numInputs
    if net.inputConnect(i, j)
      s = struct();
      s.layer = i;
      s.input = j;
      s.delays = vec(net.inputWeights{i, j}.delays);
      s.weights = rows_of(net.IW{i, j});
      iw{end + 1} = s; %#ok<AGROW>
    end
  end
end
doc.inputWeights = iw;

lw = {};
for i = 1:net.numLayers
  for k = 1:net.numLayers
    if net.layerConnect(i, k)
      s = struct();
      s.layer = i;
      s.from = k;
      s.delays = vec(net.layerWeights{i, k}.delays);
      s.weights = rows_of(net.LW{i, k});
      lw{end + 1} = s; %#ok<AGROW>
    end
  end
end
doc.layerWeights = lw;

outs = {};
for i = 1:net.numLayers
  if net.outputConnect(i)
    o = net.outputs{i};
    s = struct();
    s.layer = i;
    s.size = net.layers{i}.size;
    s.processFcns = cellstr_of(getf(o, 'processFcns', {}));
    s.processSettings = settings_of(getf(o, 'processSettings', {}));
    s.feedbackMode = getf(o, 'feedbackMode', 'none');
    s.feedbackInput = vec(getf(o, 'feedbackInput', []));
    outs{end + 1} = s; %#ok<AGROW>
  end
end
doc.outputs = outs;

fid = fopen(filename, 'w');
if fid < 0
  error('annfw_export_net:open', 'cannot write %s', filename);
end
fprintf(fid, '%s\n', enc(doc, ''));
fclose(fid);
end


function v = getf(s, f, default)
% field or property f of s, or default
if (isstruct(s) && isfield(s, f)) || (isobject(s) && isprop(s, f))
  v = s.(f);
  if isempty(v) && ~ischar(v) && ~iscell(v)
    v = default;
  end
else
  v = default;
end
end


function c = vec(x)
% a numeric vector (any orientation, scalar or empty) as a cell: always a JSON list
x = double(x);
c = num2cell(x(:)');
end


function c = rows_of(m)
% a matrix as a cell of rows: always a JSON list of lists
m = double(m);
c = cell(1, size(m, 1));
for r = 1:size(m, 1)
  c{r} = num2cell(m(r, :));
end
end


function c = cellstr_of(x)
if ischar(x)
  c = {x};
else
  c = x;
end
end


function c = settings_of(x)
% processSettings: a cell of structs; their numeric fields as lists (vectors) or lists of rows
if isstruct(x)
  x = num2cell(x);
end
c = cell(1, numel(x));
for k = 1:numel(x)
  s = x{k};
  out = struct();
  if isstruct(s)
    f = fieldnames(s);
    for n = 1:numel(f)
      v = s.(f{n});
      if isnumeric(v) || islogical(v)
        if min(size(v)) > 1
          out.(f{n}) = rows_of(v);
        elseif numel(v) == 1 && ~any(strcmp(f{n}, {'keep', 'remove', 'value', 'xmin', 'xmax', 'xmean', 'xstd', 'gain', 'xoffset', 'xrange'}))
          out.(f{n}) = double(v);
        else
          out.(f{n}) = vec(v);
        end
      elseif ischar(v)
        out.(f{n}) = v;
      end
    end
  end
  c{k} = out;
end
end


function t = enc(v, pad)
% JSON text of a struct, cell (a list), string or number
if ischar(v)
  t = ['"' esc(v) '"'];
elseif iscell(v)
  if isempty(v)
    t = '[]';
    return;
  end
  parts = cell(1, numel(v));
  flat = true;
  for k = 1:numel(v)
    parts{k} = enc(v{k}, [pad '  ']);
    flat = flat && ~isstruct(v{k}) && ~(iscell(v{k}) && ~isempty(v{k}) && iscell(v{k}{1}));
  end
  if flat
    t = ['[' strjoin(parts, ', ') ']'];
  else
    nl = char(10);
    t = ['[' nl pad '  ' strjoin(parts, [',' nl pad '  ']) nl pad ']'];
  end
elseif isstruct(v)
  f = fieldnames(v);
  parts = cell(1, numel(f));
  for k = 1:numel(f)
    parts{k} = ['"' f{k} '": ' enc(v.(f{k}), [pad '  '])];
  end
  if isempty(parts)
    t = '{}';
  else
    t = ['{' char(10) pad '  ' strjoin(parts, [',' char(10) pad '  ']) char(10) pad '}'];
  end
elseif isnumeric(v) || islogical(v)
  v = double(v);
  if numel(v) == 1
    t = num(v);
  else
    t = enc(num2cell(v(:)'), pad);
  end
else
  error('annfw_export_net:type', 'cannot write a value of class %s', class(v));
end
end


function t = num(x)
if isnan(x) || isinf(x)
  t = 'null';
elseif x == round(x) && abs(x) < 1e15
  t = sprintf('%d', x);
else
  t = sprintf('%.17g', x);
end
end


function s = esc(s)
s = strrep(s, '\', '\\');
s = strrep(s, '"', '\"');
s = strrep(s, char(10), '\n');
s = strrep(s, char(13), '\r');
s = strrep(s, char(9), '\t');
end
